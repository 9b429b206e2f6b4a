"""The WPSD solver options a bake means: the spec's, with ``sigma: auto`` resolved.

``sigma: auto`` for WPSD is a multiple of each weight row's mean weighted example
distance that :mod:`psdbake.psd.wpsd.loo` chooses from the examples' correctives (the
least leave-one-out error). Every consumer of a bake's exact WPSD field (the encoder, and
benchmarks or checks that rebuild it) takes its options from :func:`wpsd_options`, so
they all solve the same system as the baked file.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from psdbake.bake.state import Prepared
from psdbake.psd.wpsd.loo import TOLERANCE_SHARE, choose_scale


def wpsd_options(
    prep: Prepared, correctives: np.ndarray, skin_weights: np.ndarray
) -> tuple[dict[str, Any], float | None]:
    """(keyword arguments of :func:`psdbake.psd.wpsd.build`, the chosen multiple or None).

    ``correctives`` (N', V, 3) in solver order (rest first when the solver has it),
    ``skin_weights`` (V, C) the binding's per-control weights the solver uses. The
    multiple is None with an explicit ``sigma``; the ridge may move an example by at most
    TOLERANCE_SHARE of the bake tolerance.
    """
    options = prep.spec.solver.wpsd_options()
    if options["sigma"] is not None:
        return options, None
    start = 0 if prep.solver.rest_index is None else 1
    build_options = {k: v for k, v in options.items() if k != "sigma"}
    scale = choose_scale(
        prep.solver.features[start:],
        list(prep.solver.names[start:]),
        skin_weights,
        correctives,
        space=prep.binding.space,
        max_offset=TOLERANCE_SHARE * prep.tolerance,
        **build_options,
    ).scale
    return {**options, "sigma_scale": scale}, scale
