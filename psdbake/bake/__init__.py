"""psdbake.bake: the bake as stages, one package each (ARCHITECTURE.md draws them).

spec -> examples -> solve -> sample -> encode -> targets -> curves -> verify -> write, run in
order by :mod:`psdbake.bake.pipeline`; what the stages hand each other is in
:mod:`psdbake.bake.state` and :class:`psdbake.bake.encode.encoding.Encoding`.
"""
