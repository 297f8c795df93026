"""Several particles steered at once, each to its own target by its own spot of light: the
loop (:mod:`.loop`), where each leg goes (:mod:`.targets`) and the proximity rule
(:mod:`.proximity`). docs/many.md."""
