"""Many particles at once: the loop that steers each to its own target, and campaigns that
collect a condition's statistics leg by leg (``navctl campaign``)."""
