"""``--strict`` / ``output.strict: true``: every warning about the sculpts, the poses or
the weights fails the bake (exit 2, nothing written), for build steps where a warning
nobody reads is a defect shipped.

The warnings that are not about the input's sculpts, poses or weights are the notes in
:data:`NOT_ABOUT_THE_INPUT` (matched by their start): they describe what the bake did (a
previous bake replaced, compressed geometry decoded) or a property of the result the spec
already chose (a target count engines may not play, a budget-bound ``tolerance: auto``).
"""

from __future__ import annotations

from collections.abc import Sequence

from psdbake.bake.spec.model import Spec
from psdbake.errors import SpecError
from psdbake.names import plural

#: what the warnings that strict mode lets pass contain
NOT_ABOUT_THE_INPUT = (
    "replaced the previous psdbake bake",  # a re-bake
    "the input was compressed",  # decoded on read, written uncompressed
    "the baked result is",  # tolerance: auto over budget: the encoding, not the input
    " morph targets; engines ",  # more targets than some engines play
)


def blocking(warnings: Sequence[str]) -> list[str]:
    """The warnings that strict mode turns into a failure."""
    return [w for w in warnings if not any(part in w for part in NOT_ABOUT_THE_INPUT)]


def enforce(warnings: Sequence[str], spec: Spec, strict: bool) -> None:
    """With ``strict`` (``--strict``) or ``output.strict``: SpecError (exit 2) naming the
    first blocking warning and how many more there are."""
    if not (strict or spec.output.strict):
        return
    failing = blocking(warnings)
    if not failing:
        return
    where = "--strict" if strict else "output.strict"
    more = f" ({plural(len(failing) - 1, 'more warning')})" if len(failing) > 1 else ""
    raise SpecError(
        f"strict ({where}): {failing[0]}{more}; nothing written. Fix the input, or bake "
        "without strict to accept the warnings",
        path=spec.path,
    )
