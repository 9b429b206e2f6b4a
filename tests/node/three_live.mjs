// psdbake's live drivers in three.js under Node (no DOM): runtime/js/three.js attached to a
// bake parsed by GLTFLoader, each clip played by AnimationMixer at the given times, then
// live.update(); for tests/test_runtime_three.py (scalar controls and the mesh's own morph
// targets, which must be left as the mixer set them).
//
// usage: node three_live.mjs FILE JOBS_JSON
//   JOBS_JSON: [{"clip": animation index, "times": [t, ...]}, ...]
// Prints {"selfTest": [...], "frames": [{"clip", "time", "before": [...], "after": [...],
//   "rotations": {node: q}}]}: morphTargetInfluences of the mesh's first primitive before
//   and after live.update(), and every node's local rotation.
import fs from 'node:fs';
import { AnimationMixer, LoopOnce } from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { attach } from '../../runtime/js/three.js';

const [file, jobsArg] = process.argv.slice(2);
const bytes = fs.readFileSync(file);
const gltf = await new GLTFLoader().parseAsync(bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength), '');
const live = attach(gltf);
const mixer = new AnimationMixer(gltf.scene);
const mesh = live.drivers[0].objects[0];
const nodes = {};
gltf.scene.traverse((o) => { const a = gltf.parser.associations.get(o); if (a && a.nodes !== undefined) nodes[a.nodes] = o; });
const frames = [];
for (const job of JSON.parse(jobsArg)) {
  for (const time of job.times) {
    mixer.stopAllAction();
    const action = mixer.clipAction(gltf.animations[job.clip]);
    action.reset();
    action.setLoop(LoopOnce, 1);
    action.clampWhenFinished = true;
    action.play();
    mixer.setTime(time);
    const before = Array.from(mesh.morphTargetInfluences);
    live.update();
    const rotations = Object.fromEntries(Object.entries(nodes).map(([i, o]) => [i, o.quaternion.toArray()]));
    frames.push({ clip: job.clip, time, before, after: Array.from(mesh.morphTargetInfluences), rotations });
  }
}
process.stdout.write(JSON.stringify({ selfTest: live.selfTest(), frames }));
