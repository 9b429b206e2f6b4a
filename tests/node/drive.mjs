// Evaluate psdbake's drivers with the JS runtime (runtime/js) at given poses, for
// tests/test_runtime_js.py (which compares with psdbake.bake.metadata.DriverEvaluator).
//
// usage: node drive.mjs REQUEST_JSON
//   REQUEST_JSON: {"file": path of a .glb/.gltf, or "block": an extras.psdbake object,
//                  "mesh": mesh index (with "file"), "poses": [[inputs per control], ...]}
// Prints {"selfTest": {...}, "weights": [[M] per pose], "cardinal": [[N] per pose]}.
import fs from 'node:fs';
import { createDriver } from '../../runtime/js/index.js';
import { readGltfJson } from '../../runtime/js/test/glb.js';

const request = JSON.parse(fs.readFileSync(process.argv[2], 'utf8'));
const block = request.block || readGltfJson(request.file).meshes[request.mesh].extras.psdbake;
const driver = createDriver(block);
const weights = [];
const cardinal = [];
for (const pose of request.poses) {
  let o = 0;
  for (const values of pose) {
    for (const v of values) driver.inputs[o++] = v;
  }
  driver.update();
  weights.push(Array.from(driver.weights));
  cardinal.push(Array.from(driver.cardinal));
}
process.stdout.write(JSON.stringify({ selfTest: driver.selfTest(1e-9), weights, cardinal }));
