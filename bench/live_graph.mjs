// Cost per frame of psdbake's KHR_interactivity live graph (output.live: interactivity) in
// Babylon.js 9 (NullEngine), next to runtime/js on the same block; run by
// bench/live_graph.py, which writes the files.
//
// usage: node bench/live_graph.mjs WITH_GRAPH.glb WITHOUT_GRAPH.glb FRAMES
// One frame = the control joints set to the next of 64 random local rotations, then
// scene.render() (the graph runs on its tick). The graph's cost is the median CPU time per
// frame of the file with the graph minus that of the same file without it (5 runs each,
// after a warm-up); runtime/js's is Driver.update() with the same inputs. Prints JSON.
import fs from 'node:fs';
import { createRequire } from 'node:module';

const require = createRequire(new URL('../tests/node/package.json', import.meta.url));
const core = await import(require.resolve('@babylonjs/core'));
await import(require.resolve('@babylonjs/loaders/glTF/index.js'));
const { createDriver, glbJson, findBlocks } = await import('../runtime/js/index.js');
const { rng, unitQuat } = await import('../runtime/js/test/synthetic.js');
const { NullEngine, Scene, LoadAssetContainerAsync, Logger, FreeCamera, Vector3 } = core;
Logger.LogLevels = Logger.ErrorLogLevel;

const [withFile, withoutFile, framesArg] = process.argv.slice(2);
const frames = Number(framesArg);
const json = glbJson(fs.readFileSync(withFile));
const { block } = findBlocks(json)[0];
const controls = block.drivers.controls.length;
const r = rng(11);
const poses = Array.from({ length: 64 }, () => Array.from({ length: controls }, () => unitQuat(r)));

function cpuPerFrame(step) {
  const run = () => {
    const c0 = process.cpuUsage();
    for (let i = 0; i < frames; i++) step(i);
    const c = process.cpuUsage(c0);
    return (c.user + c.system) / frames;
  };
  run(); run();
  const runs = [run(), run(), run(), run(), run()].sort((a, b) => a - b);
  return runs[2];
}

async function sceneCost(file) {
  const engine = new NullEngine();
  const scene = new Scene(engine);
  new FreeCamera('camera', new Vector3(0, 0, -10), scene);
  const container = await LoadAssetContainerAsync(new Uint8Array(fs.readFileSync(file)), scene, { pluginExtension: '.glb' });
  container.addAllToScene();
  const nodes = block.drivers.controls.map((c) => scene.transformNodes.find((t) => t.name === c.node_name));
  const manager = scene.meshes.find((m) => m.morphTargetManager).morphTargetManager;
  const us = cpuPerFrame((i) => {
    const pose = poses[i & 63];
    for (let c = 0; c < controls; c++) nodes[c].rotationQuaternion.set(...pose[c]);
    scene.render();
  });
  if (!(manager.numTargets > 0)) throw new Error('no morph targets loaded');
  engine.dispose();
  return { us };
}

const graph = await sceneCost(withFile);
const plain = await sceneCost(withoutFile);
const driver = createDriver(block);
const runtime = cpuPerFrame((i) => {
  const pose = poses[i & 63];
  for (let c = 0; c < controls; c++) driver.inputs.set(pose[c], 4 * c);
  driver.update();
});
process.stdout.write(JSON.stringify({ graphUs: graph.us - plain.us, withGraphUs: graph.us, withoutGraphUs: plain.us, runtimeUs: runtime }));
