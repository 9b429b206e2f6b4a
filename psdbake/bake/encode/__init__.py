"""The encode stage: the exact PSD targets, the WPSD basis (low-rank, spectrum bounds,
spill, sigma scale) and the posed-space bound."""
