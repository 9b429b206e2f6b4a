"""The bake report: what was baked, how exact it is, and what to look at.

``BakeReport.to_json()`` is the ``--report R.json`` document (format ``psdbake_report: 1``):
per example its residual at its own pose (max vertex distance, model units, between the
baked mesh posed morph-then-skin and the sculpt) and the vertices it touches; per clip the
samples, the keys kept after reduction, the max and RMS vertex error against exact PSD/WPSD
(RMS over the clip's samples and the vertices the bake moves) and the range of the driver
weights as stored (``weight_range``) and as the cardinal / basis weights (``signed_range``;
the same unless ``output.weights: unit``), and the max error at every sampled frame
(``frame_times`` seconds, ``frame_errors`` model units: what ``psdbake plot --report``
draws); ``wpsd_encoding`` the WPSD encoding chosen (``svd`` or ``weighted_svd``; null for
PSD); totals (targets added, bytes added to the binary buffer, max bake error,
``encoding_error``: the basis' own max error over every frame, ``encoding_bound``: the max
error no encoding with as many targets can beat, seconds per stage), ``bounded_vertices``
(WPSD with ``solver.bound``: the vertices whose corrective the posed bound shortened at some
frame; null otherwise), ``sigma_scale`` (WPSD with ``sigma: auto``: the multiple of each
weight row's mean weighted example distance that leave-one-out chose,
:mod:`psdbake.psd.wpsd.loo`; null otherwise) and warnings.

The kernel the bake used: ``kernel``; ``sigma`` its width (feature units) and ``condition``
the condition number of its system. PSD: the one width and the 2-norm condition number of
the kernel matrix. WPSD: every weight row has a system of its own (its width is
``sigma_scale`` times the row's mean weighted example distance, or the explicit
``solver.sigma``), so ``sigma`` is the largest row width and ``condition`` the highest row
(1-norm) condition number, with ``sigma_range`` and ``condition_range`` giving [lowest,
highest] over the rows of every system the encoder solved (null for PSD).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

REPORT_VERSION = 1


@dataclass
class ExampleReport:
    name: str
    source: str
    residual: float
    vertices_touched: int
    regularized_vertices: int
    worst_condition: float | None


@dataclass
class ClipReport:
    name: str
    samples: int
    keys: int
    max_error: float
    weight_range: tuple[float, float]
    rms_error: float = 0.0
    frame_times: list[float] = field(default_factory=list)
    frame_errors: list[float] = field(default_factory=list)
    #: the cardinal / basis weights' range (``weight_range`` is what the file stores:
    #: [0, 1] with output.weights: unit); the far-outside warning reads this one
    signed_range: tuple[float, float] | None = None


@dataclass
class BakeReport:
    method: str
    mesh: str
    vertices: int
    tolerance: float
    sigma: float
    kernel: str
    condition: float
    targets_added: int
    total_targets: int
    bytes_added: int
    encoding_error: float
    max_bake_error: float
    examples: list[ExampleReport]
    clips: list[ClipReport]
    rebaked: bool
    encoding_bound: float = 0.0
    wpsd_encoding: str | None = None
    #: WPSD with solver.bound: vertices the posed bound shortened at some frame (psd.bound)
    bounded_vertices: int | None = None
    #: WPSD with sigma: auto: the multiple of each row's mean weighted example distance
    #: that leave-one-out chose (psd.wpsd.loo); null otherwise
    sigma_scale: float | None = None
    #: WPSD: [smallest, largest] row kernel width used (sigma_scale included); null for PSD
    sigma_range: tuple[float, float] | None = None
    #: WPSD: [lowest, highest] row condition number; null for PSD
    condition_range: tuple[float, float] | None = None
    #: output.weights (unit: every stored weight in [0, 1], bake.encode.unit) and whether
    #: that added the constant target (counted in targets_added)
    weights: str = "signed"
    constant_target: bool = False
    warnings: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    input: str | None = None
    spec: str | None = None
    output: str | None = None
    read_files: list[str] = field(default_factory=list)
    #: output.encoding joints: helper count, influences, per-clip max/RMS errors
    #: (bake.joints.prepare)
    helpers: dict | None = None
    ok: bool = True  # False: the bake failed its contract (exit 1) and ``error`` says why
    error: str | None = None

    def to_json(self) -> dict:
        data = asdict(self)
        totals = {
            k: data.pop(k)
            for k in (
                "targets_added",
                "total_targets",
                "bytes_added",
                "max_bake_error",
                "encoding_error",
                "encoding_bound",
                "seconds",
            )
        }
        for clip in data["clips"]:
            clip["weight_range"] = list(clip["weight_range"])
            clip["signed_range"] = list(clip["signed_range"] or clip["weight_range"])
        for key in ("sigma_range", "condition_range"):
            if data[key] is not None:
                data[key] = list(data[key])
        return {"psdbake_report": REPORT_VERSION, **data, "totals": totals}
