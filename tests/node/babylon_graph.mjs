// psdbake's KHR_interactivity live-driver graph (output.live: interactivity) in Babylon.js
// (NullEngine, pinned): the graph, and nothing else, sets the morph weights; for
// tests/test_live_graph.py and bench/live_graph.mjs.
//
// usage: node babylon_graph.mjs FILE JOBS_JSON_FILE
//   jobs: [{"locals": {node: [qx, qy, qz, qw, tx, ty, tz]}}] set over the rest pose (the
//   animations stopped), one frame rendered; or {"frames": n}: n frames with the clips as
//   the graph started them.
// Prints {"playing": [names of the animation groups playing after load],
//   "jobs": [{"influences": [...], "inputs": [the runtime's inputs at Babylon's pose],
//   "reference": [runtime/js weights at those inputs], "frames"?: per frame the same}]}
// Images, textures and materials are dropped before loading (no DOM; geometry only).
import fs from 'node:fs';
import { loadStripped } from './babylon_load.mjs';
import { createDriver, findBlocks } from '../../runtime/js/index.js';

const [file, jobsFile] = process.argv.slice(2);
const { json, scene, engine } = await loadStripped(file);
await scene.whenReadyAsync();
const { mesh: meshIndex, block } = findBlocks(json)[0];
const driver = createDriver(block);
const nodes = new Map();
for (const obj of [...scene.transformNodes, ...scene.meshes]) {
  for (const p of obj._internalMetadata?.gltf?.pointers || []) {
    const m = /^\/nodes\/(\d+)$/.exec(p);
    if (m && obj.rotationQuaternion && !nodes.has(Number(m[1]))) nodes.set(Number(m[1]), obj);
  }
}
const meshNode = json.nodes.findIndex((n) => n.mesh === meshIndex);
const morphMesh = scene.meshes.find((m) => m.morphTargetManager && (m._internalMetadata?.gltf?.pointers || []).some((p) => p.startsWith(`/nodes/${meshNode}`) || p.startsWith(`/meshes/${meshIndex}`))) || scene.meshes.find((m) => m.morphTargetManager);
const manager = morphMesh.morphTargetManager;
const rest = new Map([...nodes].map(([i, o]) => [i, [...o.rotationQuaternion.asArray(), ...o.position.asArray()]]));
scene.render();
const playing = scene.animationGroups.filter((g) => g.isPlaying).map((g) => g.name);

function sample() {
  // the runtime's inputs read from Babylon's nodes as they are now
  let o = 0;
  for (const c of driver.controls) {
    if (c.kindName === 'rotation') { driver.inputs.set(nodes.get(c.node).rotationQuaternion.asArray(), o); o += 4; }
    else if (c.kindName === 'translation') { driver.inputs.set(nodes.get(c.node).position.asArray(), o); o += 3; }
    else { driver.inputs[o] = manager.getTarget(c.target).influence; o += 1; }
  }
  const reference = Array.from(driver.update());
  const first = block.targets.first;
  const influences = [];
  for (let k = 0; k < block.targets.count; k++) influences.push(manager.getTarget(first + k).influence);
  return { influences, inputs: Array.from(driver.inputs), reference };
}

const out = [];
for (const job of JSON.parse(fs.readFileSync(jobsFile, 'utf8'))) {
  if (job.frames !== undefined) {
    const frames = [];
    for (let f = 0; f < job.frames; f++) {
      await new Promise((resolve) => setTimeout(resolve, job.interval || 20)); // clock time
      scene.render();
      frames.push(sample());
    }
    out.push({ frames });
    continue;
  }
  for (const g of scene.animationGroups) g.stop();
  for (const [i, v] of rest) { nodes.get(i).rotationQuaternion.set(v[0], v[1], v[2], v[3]); nodes.get(i).position.set(v[4], v[5], v[6]); }
  for (const [i, v] of Object.entries(job.locals)) {
    const n = nodes.get(Number(i));
    if (!n) continue;
    n.rotationQuaternion.set(v[0], v[1], v[2], v[3]);
    n.position.set(v[4], v[5], v[6]);
  }
  scene.render();
  out.push(sample());
}
process.stdout.write(JSON.stringify({ playing, jobs: out }));
engine.dispose();
