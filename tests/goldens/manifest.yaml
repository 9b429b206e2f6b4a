# Golden outputs of every fixture bake, compared by tests/test_goldens.py (psdbake diff).
# `make goldens` regenerates them (psdbake bake --manifest this-file); see
# docs/build-systems.md for when to. Paths are relative to this folder.
jobs:
  - {input: ../../fixtures/elbow/elbow.glb, spec: ../../fixtures/elbow/elbow.psd.yaml, output: elbow.psd.glb}
  - {input: ../../fixtures/elbow/elbow.glb, spec: ../../fixtures/elbow/elbow.wpsd.yaml, output: elbow.wpsd.glb}
  - {input: ../../fixtures/finger/finger.glb, spec: ../../fixtures/finger/finger.psd.yaml, output: finger.psd.glb}
  - {input: ../../fixtures/finger/finger.glb, spec: ../../fixtures/finger/finger.wpsd.yaml, output: finger.wpsd.glb}
  - {input: ../../fixtures/morphs/morphs.glb, spec: ../../fixtures/morphs/morphs.psd.yaml, output: morphs.psd.glb}
  - {input: ../../fixtures/shoulder/shoulder.glb, spec: ../../fixtures/shoulder/shoulder.psd.yaml, output: shoulder.psd.glb}
