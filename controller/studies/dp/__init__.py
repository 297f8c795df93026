"""Dynamic programming: the Bellman-optimal policies of the model (``navctl optimize --method
dp``), their lattice chains and solvers, and the tables they give."""
