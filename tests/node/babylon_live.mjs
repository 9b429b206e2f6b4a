// psdbake's live drivers in Babylon.js (NullEngine, no GPU): runtime/js/babylon.js attached
// to a bake loaded by @babylonjs/loaders, for tests/test_runtime_babylon.py.
//
// usage: node babylon_live.mjs FILE JOBS_JSON_FILE
//   jobs: [{"clipIndex": i, "time": seconds} | {"locals": {node: [qx, qy, qz, qw, tx, ty, tz]}}]
//   A clip job plays the animation group and renders one frame at that time; a locals job
//   sets those nodes' rotationQuaternion / position over the rest pose and renders.
// Prints {"selfTest": [...], "jobs": [{"influences": [...] (every target of primitive 0),
//   "locals": {node: [q..., t...]} (every node)}]}.
// Images, textures and materials are dropped before loading (no DOM; geometry only).
import fs from 'node:fs';
import { loadStripped } from './babylon_load.mjs';
import { attach } from '../../runtime/js/babylon.js';

const [file, jobsFile] = process.argv.slice(2);
const { json, scene, engine } = await loadStripped(file);
const live = attach(scene, json);
const { objects } = live.drivers[0];
const nodes = new Map();
for (const obj of [...scene.transformNodes, ...scene.meshes]) {
  for (const p of obj._internalMetadata?.gltf?.pointers || []) {
    const m = /^\/nodes\/(\d+)$/.exec(p);
    if (m && obj.rotationQuaternion && !nodes.has(Number(m[1]))) nodes.set(Number(m[1]), obj);
  }
}
const rest = new Map([...nodes].map(([i, o]) => [i, [...o.rotationQuaternion.asArray(), ...o.position.asArray()]]));
for (const g of scene.animationGroups) g.stop();

const out = [];
for (const job of JSON.parse(fs.readFileSync(jobsFile, 'utf8'))) {
  for (const g of scene.animationGroups) g.stop();
  for (const [i, v] of rest) { nodes.get(i).rotationQuaternion.set(v[0], v[1], v[2], v[3]); nodes.get(i).position.set(v[4], v[5], v[6]); }
  if (job.clip !== undefined) {
    const group = scene.animationGroups[job.clipIndex]; // the loader names unnamed clips its own way
    group.start(false, 1.0);
    group.goToFrame(job.time * 60); // the loader's animation groups run at 60 frames per second
    group.pause();
  } else {
    for (const [i, v] of Object.entries(job.locals)) {
      const n = nodes.get(Number(i));
      if (!n) continue; // a node Babylon made no TransformNode for: it stays at rest (and is not reported)
      n.rotationQuaternion.set(v[0], v[1], v[2], v[3]);
      n.position.set(v[4], v[5], v[6]);
    }
  }
  scene.render(); // animate(), then onBeforeRenderObservable: the adapter's update()
  const manager = objects[0].morphTargetManager;
  const influences = [];
  for (let k = 0; k < manager.numTargets; k++) influences.push(manager.getTarget(k).influence);
  const locals = {};
  for (const [i, o] of nodes) locals[i] = [...o.rotationQuaternion.asArray(), ...o.position.asArray()];
  out.push({ influences, locals });
}
process.stdout.write(JSON.stringify({ selfTest: live.selfTest(), jobs: out }));
engine.dispose();
