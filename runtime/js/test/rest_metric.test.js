// drivers.falloff.rest_metric (issue 26): the rest share's distances in a joint-weighted
// metric. A block without the field (every file baked before it) plays exactly as before;
// weights of 1 are the kernel's own metric, the same bits; other weights change only the
// rest share; a bad field is refused naming it.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { createDriver, parseBlock, BlockError } from '../index.js';
import { block as syntheticBlock, rng, unitQuat } from './synthetic.js';

const N = 9;
const C = 6;

function poses(count, seed) {
  const r = rng(seed);
  return Array.from({ length: count }, () => Array.from({ length: C }, () => unitQuat(r)));
}

function play(block, list) {
  const driver = createDriver(block);
  return list.map((pose) => {
    pose.forEach((q, c) => driver.inputs.set(q, 4 * c));
    driver.update();
    return { weights: Array.from(driver.weights), cardinal: Array.from(driver.cardinal) };
  });
}

// features near rest: the rest share's fade is where the poses land, so it acts
function nearRest(seed) {
  const b = syntheticBlock(N, C, seed);
  b.drivers.features = b.drivers.features.map((row) => row.map((v) => 0.3 * v));
  return b;
}

function posesNear(b, count, seed) {
  // each control's rest rotation turned a little: poses around rest and the examples
  const r = rng(seed);
  return Array.from({ length: count }, () => b.drivers.controls.map((c) => {
    const q = c.rest_rotation;
    const h = [0.2 * (r() - 0.5), 0.2 * (r() - 0.5), 0.2 * (r() - 0.5)];
    const w = Math.sqrt(1 - h[0] * h[0] - h[1] * h[1] - h[2] * h[2]);
    return [ // q * (h, w)
      q[3] * h[0] + q[0] * w + q[1] * h[2] - q[2] * h[1],
      q[3] * h[1] - q[0] * h[2] + q[1] * w + q[2] * h[0],
      q[3] * h[2] + q[0] * h[1] - q[1] * h[0] + q[2] * w,
      q[3] * w - q[0] * h[0] - q[1] * h[1] - q[2] * h[2],
    ];
  }));
}

test('a block without rest_metric plays as the kernel metric, and unit weights are the same bits', () => {
  const old = nearRest(3);
  assert.equal(parseBlock(old).falloff.restMetric, null);
  const ones = structuredClone(old);
  ones.drivers.falloff.rest_metric = new Array(C).fill(1);
  const list = [...posesNear(old, 40, 5), ...poses(10, 6)];
  assert.deepEqual(play(ones, list), play(old, list));
});

test('rest_metric weighs the rest share only: it changes the fade near rest, never the kernel', () => {
  const old = nearRest(3);
  const weighted = structuredClone(old);
  weighted.drivers.falloff.rest_metric = [1, 0.05, 0.05, 0.05, 0.05, 0.05];
  const list = posesNear(old, 60, 7);
  const a = play(old, list);
  const b = play(weighted, list);
  let changed = 0;
  for (let p = 0; p < list.length; p++) {
    // c = coverage * c_raw with one scalar per pose: the ratio is the same for every example
    const ratios = [];
    for (let k = 0; k < N; k++) {
      if (Math.abs(a[p].cardinal[k]) > 1e-9) ratios.push(b[p].cardinal[k] / a[p].cardinal[k]);
      else assert.ok(Math.abs(b[p].cardinal[k]) <= 1e-9 || Math.abs(a[p].cardinal[k]) === 0);
    }
    for (const q of ratios) assert.ok(Math.abs(q - ratios[0]) <= 1e-9 * Math.max(1, Math.abs(ratios[0])));
    if (ratios.length && Math.abs(ratios[0] - 1) > 1e-6) changed++;
  }
  assert.ok(changed > 0, 'the weighted metric moved no pose\'s fade');
});

test('a file\'s weights play divided by the largest: [1e308, ...] as [1, ...], never NaN', () => {
  const old = nearRest(3);
  const unit = structuredClone(old);
  unit.drivers.falloff.rest_metric = [1, 0.05, 0.05, 0.05, 0.05, 0.05];
  const huge = structuredClone(old);
  huge.drivers.falloff.rest_metric = [1e308, 5e306, 5e306, 5e306, 5e306, 5e306];
  const list = posesNear(old, 20, 9);
  const a = play(unit, list);
  const b = play(huge, list);
  for (let p = 0; p < list.length; p++) {
    for (let k = 0; k < N; k++) {
      assert.ok(Number.isFinite(b[p].cardinal[k]));
      assert.ok(Math.abs(a[p].cardinal[k] - b[p].cardinal[k]) <= 1e-12);
    }
  }
});

test('a bad rest_metric is refused naming the field', () => {
  const cases = [
    [(f) => { f.rest_metric = [1, 2]; }, /drivers\.falloff\.rest_metric must have 6 entries/],
    [(f) => { f.rest_metric = [1, 1, 1, 'x', 1, 1]; }, /drivers\.falloff\.rest_metric\[3\] must be a finite number/],
    [(f) => { f.rest_metric = [1, 1, -1, 1, 1, 1]; }, /drivers\.falloff\.rest_metric must be finite weights > 0/],
    [(f) => { f.rest_metric = new Array(C).fill(0); }, /drivers\.falloff\.rest_metric must be finite weights > 0/],
  ];
  for (const [mutate, pattern] of cases) {
    const b = nearRest(3);
    mutate(b.drivers.falloff);
    assert.throws(() => parseBlock(b), (e) => e instanceof BlockError && pattern.test(e.message));
  }
});
