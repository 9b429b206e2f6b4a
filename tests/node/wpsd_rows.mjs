// psdbake's exact WPSD on the CPU side of the JS runtime (runtime/js WpsdRows, wpsdDeltas)
// at given poses, for tests/test_live_gpu.py (which compares with psdbake's own).
//
// usage: node wpsd_rows.mjs REQUEST_JSON
//   REQUEST_JSON: {"file": a .glb, "mesh": mesh index, "poses": [[inputs per control], ...],
//                  "linear": [[V x 9 per pose] ...] | null}
// Prints {"tables": [[U * N] per pose], "deltas": [[V * 3] per pose], "scales": [[U] per
// pose]} (scales: each row's bound limit multiple, 1 without a between bound).
import fs from 'node:fs';
import { createDriver, WpsdRows, wpsdDeltas } from '../../runtime/js/index.js';
import { readGlb } from './glb_accessors.mjs';

const request = JSON.parse(fs.readFileSync(process.argv[2], 'utf8'));
const { json, accessor } = readGlb(request.file);
const block = json.meshes[request.mesh].extras.psdbake;
const driver = createDriver(block);
const acc = block.gpu.accessors;
const rows = new WpsdRows(driver, block, accessor(acc.rows));
const vertex = accessor(acc.vertex);
const positions = accessor(acc.positions);
const lengths = acc.lengths !== undefined ? accessor(acc.lengths) : undefined;
const out = new Float64Array(vertex.length / 2 * 3);
const tables = [];
const deltas = [];
const scales = [];
request.poses.forEach((pose, p) => {
  let o = 0;
  for (const values of pose) for (const v of values) driver.inputs[o++] = v;
  const linear = request.linear ? Float64Array.from(request.linear[p]) : undefined;
  wpsdDeltas(rows, vertex, positions, out, linear, lengths);
  tables.push(Array.from(rows.table));
  deltas.push(Array.from(out));
  scales.push(Array.from(rows.limitScale));
});
process.stdout.write(JSON.stringify({ tables, deltas, scales }));
