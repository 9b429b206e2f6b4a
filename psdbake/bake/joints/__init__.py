"""Helper joints (``output.encoding: joints``): the fit, its input from the pipeline, live
drivers, and the branch that runs them."""
