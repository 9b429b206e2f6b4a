// The JavaScript runtime's cost per frame (runtime/js, Driver.update) at 16, 64 and 256
// examples x 4, 20 and 60 rotation controls, in node.
//
// usage: node bench/runtime_js.mjs [--json]
//
// Blocks are synthetic but shaped as psdbake writes them (format 1): rotvec controls with
// random rest rotations, N examples (rest first) at random rotations, the default Gaussian
// kernel, the default falloff (own radii, rest share), E selecting one target per
// non-rest example (PSD). A and the radii are random: the cost does not depend on their
// values. One frame = fill the inputs (a local quaternion per control, cycling through 64
// prepared poses) + update(). Also "moved 2": each example moves 2 controls, the others
// at rest (sculpted examples). Per cell: 5 runs of max(2,000, 2e6 / (N C)) frames after a
// warm-up; the median run's CPU time is reported, in microseconds per frame (and its wall
// time, which on a loaded machine also counts other processes' turns).
import { block, rng, unitQuat } from '../runtime/js/test/synthetic.js';

// --runtime PATH: time another copy of index.js (for A/B comparisons in one sitting)
const at = process.argv.indexOf('--runtime');
const { createDriver } = await import(at > 0 ? process.argv[at + 1] : '../runtime/js/index.js');

function measure(n, controls, moved) {
  const driver = createDriver(block(n, controls, 1000 * n + controls, moved));
  const r = rng(7);
  const poses = Array.from({ length: 64 }, () => {
    const p = new Float64Array(4 * controls);
    for (let c = 0; c < controls; c++) p.set(unitQuat(r), 4 * c);
    return p;
  });
  const frames = Math.max(2000, Math.round(2e6 / (n * controls)));
  // CPU time of this thread (process.cpuUsage: user + system), not wall time: on a shared
  // machine the wall clock also counts the time other processes hold the core
  const run = () => {
    const c0 = process.cpuUsage();
    const t0 = process.hrtime.bigint();
    for (let i = 0; i < frames; i++) {
      driver.inputs.set(poses[i & 63]);
      driver.update();
    }
    const wall = Number(process.hrtime.bigint() - t0) / 1e3 / frames;
    const c = process.cpuUsage(c0);
    return { cpu: (c.user + c.system) / frames, wall };
  };
  run(); run(); // warm-up: the optimising compiler
  const runs = [run(), run(), run(), run(), run()];
  const cpu = runs.map((x) => x.cpu).sort((a, b) => a - b);
  const wall = runs.map((x) => x.wall).sort((a, b) => a - b);
  return { examples: n, controls, moved: moved ?? controls, frames, microseconds: cpu[2], min: cpu[0], max: cpu[4], wall: wall[2] };
}

const rows = [];
for (const n of [16, 64, 256]) for (const c of [4, 20, 60]) rows.push(measure(n, c));
// sculpted examples: each moves 2 controls, the others stay at rest
for (const n of [64, 256]) for (const c of [20, 60]) rows.push(measure(n, c, 2));
if (process.argv.includes('--json')) {
  process.stdout.write(JSON.stringify({ node: process.version, rows }, null, 2) + '\n');
} else {
  console.log(`psdbake runtime (runtime/js), node ${process.version}: CPU microseconds per frame (median of 5 runs)`);
  console.log('examples  controls  moved  us/frame   (min-max)    wall us/frame');
  for (const row of rows) {
    console.log(`${String(row.examples).padStart(8)}  ${String(row.controls).padStart(8)}  ${String(row.moved).padStart(5)}  ${row.microseconds.toFixed(2).padStart(8)}   (${row.min.toFixed(2)}-${row.max.toFixed(2)})  ${row.wall.toFixed(2).padStart(8)}`);
  }
}
