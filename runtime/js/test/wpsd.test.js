// node --test runtime/js/test: the CPU part of exact live WPSD (output.live: gpu):
// Driver.controlSqDistances, WpsdRows (the U x N row table) and wpsdDeltas, on synthetic
// blocks. The Python reference comparison on real bakes is tests/test_live_gpu.py.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { createDriver, WpsdRows, wpsdDeltas, BlockError } from '../index.js';
import { block as syntheticBlock, rng } from './synthetic.js';

const N = 6;
const C = 3;

// a gpu section and its rows accessor (float32 part + rest) for rows `w` (U x C); the
// cardinal form, sigma and falloff are the drivers' own (so a row of all ones is PSD)
function withGpu(block, w, extra = {}) {
  const d = block.drivers;
  const L = C + 1 + N * N + 4 * N;
  const rec = new Float64Array(w.length * L);
  w.forEach((row, u) => {
    const o = u * L;
    row.forEach((v, c) => { rec[o + c] = v; });
    rec[o + C] = d.sigma;
    d.matrix.forEach((r, a) => r.forEach((v, b) => { rec[o + C + 1 + a * N + b] = v; }));
    for (let k = 0; k < N; k++) {
      const h = d.falloff.radii[k];
      rec[o + C + 1 + N * N + N + k] = h === 'none' ? 0 : h;
      rec[o + C + 1 + N * N + 2 * N + k] = d.falloff.widths[k];
      rec[o + C + 1 + N * N + 3 * N + k] = h === 'none' ? 2 : 0;
    }
  });
  const rows = new Float32Array(2 * rec.length);
  rec.forEach((v, j) => { rows[2 * j] = v; rows[2 * j + 1] = v - Math.fround(v); });
  const gpu = {
    version: 1, example_count: N, control_count: C, row_count: w.length, vertex_count: 1, kernel: d.kernel,
    normalize: d.normalize, clamp: d.clamp, falloff: true, rest_share: d.falloff.rest_share,
    rest_power: d.falloff.rest_power, bound: true, accessors: {}, ...extra,
  };
  return { block: { ...block, gpu }, rows };
}

// a pose near a random example (its rotation vectors, each turned by up to 0.1 rad per
// axis): the synthetic falloff leaves poses far from every example at weight 0
function pose(driver, seed) {
  const r = rng(seed);
  const { N: n, D, features } = driver.spec;
  const k = Math.floor(r() * n);
  driver.controls.forEach((c, i) => {
    const v = [0, 1, 2].map((j) => features[k * D + c.column + j] / c.scale + 0.2 * (r() - 0.5));
    const a = Math.hypot(...v);
    const s = a > 0 ? Math.sin(a / 2) / a : 0.5;
    const [bx, by, bz, bw] = [v[0] * s, v[1] * s, v[2] * s, Math.cos(a / 2)];
    const [ax, ay, az, aw] = c.rest;
    const q = [ // q_rest * q
      aw * bx + bw * ax + ay * bz - az * by,
      aw * by + bw * ay + az * bx - ax * bz,
      aw * bz + bw * az + ax * by - ay * bx,
      aw * bw - ax * bx - ay * by - az * bz,
    ];
    for (let j = 0; j < 4; j++) driver.inputs[4 * i + j] = q[j];
  });
}

test('per-control squared distances sum to the drivers\' distances', () => {
  const driver = createDriver(syntheticBlock(N, C, 11));
  const sq = new Float64Array(C * N);
  for (let s = 0; s < 20; s++) {
    pose(driver, 100 + s);
    driver.controlSqDistances(sq);
    driver.update();
    for (let k = 0; k < N; k++) {
      let total = 0;
      for (let c = 0; c < C; c++) total += sq[c * N + k];
      assert.ok(Math.abs(Math.sqrt(total) - driver.distances[k]) <= 1e-12, `${k}: ${Math.sqrt(total)} vs ${driver.distances[k]}`);
    }
  }
});

test('a row weighting every control by 1 is the PSD cardinal weights', () => {
  const base = syntheticBlock(N, C, 12);
  const { block, rows } = withGpu(base, [[0.5, 0, 0], [1, 1, 1]]);
  const driver = createDriver(block);
  const table = new WpsdRows(driver, block, rows);
  let worst = 0;
  let moved = 0;
  for (let s = 0; s < 50; s++) {
    pose(driver, 200 + s);
    table.update();
    driver.update();
    for (let k = 0; k < N; k++) {
      worst = Math.max(worst, Math.abs(table.table[N + k] - driver.cardinal[k]));
      moved = Math.max(moved, Math.abs(driver.cardinal[k]));
      assert.equal(table.table32[N + k], Math.fround(table.table[N + k]));
    }
  }
  assert.ok(moved > 1e-3, `${moved}`);
  assert.ok(worst <= 1e-13, `${worst}`);
});

test('wpsdDeltas: the per-vertex sum, and the bound shortens a vertex over its limit', () => {
  const { block, rows } = withGpu(syntheticBlock(N, C, 13), [[1, 1, 1]], { vertex_count: 2 });
  const driver = createDriver(block);
  const table = new WpsdRows(driver, block, rows);
  const positions = Float32Array.from({ length: 2 * N * 3 }, (_, j) => Math.sin(j));
  const identity = Float64Array.from([1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 0, 0, 0, 1, 0, 0, 0, 1]);
  pose(driver, 300);
  const free = wpsdDeltas(table, Float32Array.from([0, 0, 0, 0]), positions, new Float64Array(6), identity);
  const c = table.table;
  for (let i = 0; i < 2; i++) for (let x = 0; x < 3; x++) {
    let want = 0;
    for (let k = 0; k < N; k++) want += c[k] * positions[3 * (i * N + k) + x];
    assert.ok(Math.abs(free[3 * i + x] - want) <= 1e-14);
  }
  const len = Math.hypot(free[0], free[1], free[2]);
  const limit = 0.25 * len; // vertex 0 moved 4x its limit: shortened to <= 1.048 limit
  const bounded = wpsdDeltas(table, Float32Array.from([0, limit, 0, 10 * len]), positions, new Float64Array(6), identity);
  const after = Math.hypot(bounded[0], bounded[1], bounded[2]);
  assert.ok(after <= 1.0478 * limit && after >= limit, `${after} vs ${limit}`);
  assert.ok(Math.abs(bounded[0] / after - free[0] / len) <= 1e-12, `${bounded[0] / after} vs ${free[0] / len}`); // direction kept
  for (let x = 3; x < 6; x++) assert.equal(bounded[x], free[x]); // within its limit: untouched
});

test('the rest example not stored (rest_index): the same deltas', () => {
  const made = withGpu(syntheticBlock(N, C, 15), [[1, 1, 1], [0.5, 0.25, 1]], { vertex_count: 3 });
  const driver = createDriver(made.block);
  const all = new WpsdRows(driver, made.block, made.rows);
  const skipped = { ...made.block, gpu: { ...made.block.gpu, rest_index: 0 } };
  const some = new WpsdRows(driver, skipped, made.rows);
  assert.equal(some.K, N - 1);
  const full = Float32Array.from({ length: 3 * N * 3 }, (_, j) => (j % (3 * N) < 3 ? 0 : Math.cos(j)));
  const stored = full.filter((_, j) => j % (3 * N) >= 3); // vertex-major: entry 0 of each vertex out
  const vertex = Float32Array.from([0, 0, 1, 0, 1, 0]);
  const linear = new Float64Array(27);
  pose(driver, 400);
  const a = wpsdDeltas(all, vertex, full, new Float64Array(9), linear);
  const b = wpsdDeltas(some, vertex, stored, new Float64Array(9), linear);
  assert.ok(a.some((v) => Math.abs(v) > 1e-3));
  assert.deepEqual(Array.from(b), Array.from(a));
});

test('gpu sections this runtime cannot read are refused', () => {
  const base = syntheticBlock(N, C, 14);
  const { block, rows } = withGpu(base, [[1, 1, 1]]);
  const driver = createDriver(block);
  assert.throws(() => new WpsdRows(driver, base, rows), BlockError);
  assert.throws(() => new WpsdRows(driver, { ...block, gpu: { ...block.gpu, version: 2 } }, rows), /gpu.version/);
  assert.throws(() => new WpsdRows(driver, { ...block, gpu: { ...block.gpu, example_count: N + 1 } }, rows), /examples/);
  assert.throws(() => new WpsdRows(driver, block, rows.subarray(2)), /rows accessor/);
  assert.throws(() => new WpsdRows(driver, { ...block, gpu: { ...block.gpu, kernel: 'nope' } }, rows), /gpu.kernel/);
  assert.throws(() => new WpsdRows(driver, { ...block, gpu: { ...block.gpu, rest_index: N } }, rows), /rest_index/);
});

// psdbake.psd.bound.between_share of one row at distances r (N), radii h (N), share s
function betweenShare(r, h, s) {
  let prod = 1;
  for (let k = 0; k < r.length; k++) {
    let t = h[k] === 'none' ? 1 : (r[k] - s * h[k]) / ((1 - s) * h[k]);
    t = Math.min(Math.max(t, 0), 1);
    prod *= t * t * (3 - 2 * t);
  }
  return 1 - prod;
}

test('between_factor: the limit is b_i (1 + (F - 1) n_u), n_u from the row\'s distances', () => {
  const base = syntheticBlock(N, C, 16);
  const plainMade = withGpu(base, [[1, 1, 1]], { vertex_count: 1 });
  const made = withGpu(base, [[1, 1, 1]], { vertex_count: 1, between_factor: 1.5, between_share: 0.5 });
  const driver = createDriver(made.block);
  const plain = new WpsdRows(driver, plainMade.block, plainMade.rows);
  const loose = new WpsdRows(driver, made.block, made.rows);
  assert.equal(plain.between, null);
  assert.equal(plain.table32.length, N);
  assert.equal(loose.table32.length, N + 1); // the table, then the row's multiple
  const positions = Float32Array.from({ length: N * 3 }, (_, j) => Math.sin(j + 1));
  const identity = Float64Array.from([1, 0, 0, 0, 1, 0, 0, 0, 1]);
  const radii = base.drivers.falloff.radii;
  let inside = 0;
  let between = 0;
  for (let s = 0; s < 40; s++) {
    pose(driver, 500 + s);
    const free = wpsdDeltas(plain, Float32Array.from([0, 0]), positions, new Float64Array(3), identity);
    const len = Math.hypot(free[0], free[1], free[2]);
    if (len < 1e-6) continue;
    const limit = 0.25 * len; // 4x over the plain limit: shortened by both
    const a = wpsdDeltas(plain, Float32Array.from([0, limit]), positions, new Float64Array(3), identity);
    const b = wpsdDeltas(loose, Float32Array.from([0, limit]), positions, new Float64Array(3), identity);
    driver.update();
    const m = 1 + 0.5 * betweenShare(driver.distances, radii, 0.5);
    assert.ok(Math.abs(loose.limitScale[0] - m) <= 1e-12, `${loose.limitScale[0]} vs ${m}`);
    assert.equal(loose.table32[N], Math.fround(m));
    assert.equal(plain.limitScale[0], 1);
    const la = Math.hypot(a[0], a[1], a[2]);
    const lb = Math.hypot(b[0], b[1], b[2]);
    assert.ok(la <= 1.0478 * limit && la >= limit, `${la} vs ${limit}`);
    assert.ok(lb <= 1.0478 * m * limit && lb >= m * limit, `${lb} vs ${m * limit}`);
    if (m > 1) between++;
    if (m === 1.5) inside++;
  }
  assert.ok(between > 5 && inside > 0, `${between} poses between, ${inside} deep`);
});

test('between_factor / between_share that a runtime cannot use are refused', () => {
  const base = syntheticBlock(N, C, 17);
  const { block, rows } = withGpu(base, [[1, 1, 1]]);
  const driver = createDriver(block);
  const w = (extra) => new WpsdRows(driver, { ...block, gpu: { ...block.gpu, ...extra } }, rows);
  assert.throws(() => w({ between_factor: 1.5 }), /between_share/);
  assert.throws(() => w({ between_share: 0.5 }), /between_factor/);
  assert.throws(() => w({ between_factor: 0.5, between_share: 0.5 }), /between_factor must be >= 1/);
  assert.throws(() => w({ between_factor: 1.5, between_share: 1 }), /between_share in \[0, 1\)/);
  assert.throws(() => w({ between_factor: '1.5', between_share: 0.5 }), /finite number/);
  assert.throws(() => w({ between_factor: 1.5, between_share: 0.5, falloff: false }), /needs gpu.falloff/);
  assert.throws(() => w({ between_factor: 1.5, between_share: 0.5, bound: false }), /needs gpu.falloff/);
  assert.equal(w({ between_factor: 1.5, between_share: 0.5 }).between[0], 1.5);
});

test('length_factor: deep between the examples the limit follows sum_k c b_ik', () => {
  const base = syntheticBlock(N, C, 18);
  const rule = { between_factor: 1.5, between_share: 0.5, accessors: { lengths: 0 } };
  const looseMade = withGpu(base, [[1, 1, 1]], { vertex_count: 1, between_factor: 1.5, between_share: 0.5 });
  const made = withGpu(base, [[1, 1, 1]], { vertex_count: 1, ...rule, length_factor: 1.1, length_floor: 0.7 });
  const driver = createDriver(made.block);
  const loose = new WpsdRows(driver, looseMade.block, looseMade.rows);
  const follow = new WpsdRows(driver, made.block, made.rows);
  assert.equal(loose.lengths, null);
  assert.equal(follow.table32.length, N + 2); // the table, the row's multiple, its share
  const positions = Float32Array.from({ length: N * 3 }, (_, j) => Math.sin(j + 1));
  const lengths = Float32Array.from({ length: N }, (_, k) => 0.05 * (k + 1));
  const identity = Float64Array.from([1, 0, 0, 0, 1, 0, 0, 0, 1]);
  assert.throws(() => wpsdDeltas(follow, Float32Array.from([0, 1]), positions, new Float64Array(3), identity), /lengths accessor/);
  let held = 0;
  for (let s = 0; s < 40; s++) {
    pose(driver, 700 + s);
    const free = wpsdDeltas(loose, Float32Array.from([0, 0]), positions, new Float64Array(3), identity);
    const len = Math.hypot(free[0], free[1], free[2]);
    if (len < 1e-6) continue;
    const b = 0.5 * len;
    const a = wpsdDeltas(loose, Float32Array.from([0, b]), positions, new Float64Array(3), identity);
    const f = wpsdDeltas(follow, Float32Array.from([0, b]), positions, new Float64Array(3), identity, lengths);
    let l = 0;
    for (let k = 0; k < N; k++) l += follow.table[k] * lengths[k];
    const n = betweenShare(driver.distances, base.drivers.falloff.radii, 0.5);
    const outer = b * (1 + 0.5 * n);
    const want = outer + n * Math.min(Math.max(1.1 * l, 0.7 * b) - outer, 0);
    assert.ok(Math.abs(follow.share[0] - n) <= 1e-12 && follow.table32[N + 1] === Math.fround(n));
    const la = Math.hypot(a[0], a[1], a[2]);
    const lf = Math.hypot(f[0], f[1], f[2]);
    assert.ok(lf <= 1.0478 * want * (1 + 1e-12), `${lf} vs ${want}`);
    assert.ok(len <= want || lf >= want * (1 - 1e-12), `${lf} vs ${want}`);
    if (want < outer - 1e-9 && lf < la - 1e-9) held++;
  }
  assert.ok(held > 0, 'some pose is held by the length rule');
});

test('length_factor / length_floor that a runtime cannot use are refused', () => {
  const base = syntheticBlock(N, C, 19);
  const between = { between_factor: 1.5, between_share: 0.5, accessors: { lengths: 0 } };
  const { block, rows } = withGpu(base, [[1, 1, 1]], between);
  const driver = createDriver(block);
  const w = (extra) => new WpsdRows(driver, { ...block, gpu: { ...block.gpu, ...extra } }, rows);
  assert.throws(() => w({ length_factor: 1.1 }), /length_floor/);
  assert.throws(() => w({ length_floor: 0.7 }), /length_factor/);
  assert.throws(() => w({ length_factor: 0, length_floor: 0.7 }), /length_factor must be > 0/);
  assert.throws(() => w({ length_factor: 1.1, length_floor: 1.5 }), /length_floor in \[0, 1\]/);
  assert.throws(() => w({ length_factor: '1.1', length_floor: 0.7 }), /finite number/);
  assert.throws(() => w({ length_factor: 1.1, length_floor: 0.7, between_factor: undefined, between_share: undefined }), /needs gpu.between_factor/);
  assert.throws(() => w({ length_factor: 1.1, length_floor: 0.7, accessors: {} }), /lengths accessor/);
  assert.deepEqual(Array.from(w({ length_factor: 1.1, length_floor: 0.7 }).lengths), [1.1, 0.7]);
});
