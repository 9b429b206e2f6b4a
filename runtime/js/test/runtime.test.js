// node --test runtime/js/test: the runtime on the committed golden bakes (their test
// vectors), block validation, and allocation-free updates.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { Session } from 'node:inspector/promises';
import { createDriver, evaluate, findBlocks, parseBlock, selfTest, BlockError } from '../index.js';
import { readGltfJson } from './glb.js';
import { block as syntheticBlock } from './synthetic.js';

const here = path.dirname(fileURLToPath(import.meta.url));
const goldens = path.resolve(here, '../../../tests/goldens');
const files = fs.readdirSync(goldens).filter((f) => f.endsWith('.glb')).sort();

function goldenBlock(name) {
  const found = findBlocks(readGltfJson(path.join(goldens, name)));
  assert.equal(found.length, 1, name);
  return found[0].block;
}

test('every golden bake has psdbake drivers with test vectors', () => {
  assert.ok(files.length >= 6, files.join(', '));
  for (const f of files) assert.ok(goldenBlock(f).drivers.test_vectors.length >= 5, f);
});

for (const f of files) {
  test(`selfTest passes within 1e-9 on ${f}`, () => {
    const result = selfTest(goldenBlock(f), 1e-9);
    assert.equal(result.failures.length, 0, JSON.stringify(result.failures));
    assert.ok(result.ok);
    assert.ok(result.maxError <= 1e-9, String(result.maxError));
  });
}

test('selfTest reports a vector the runtime does not reproduce', () => {
  const block = structuredClone(goldenBlock('elbow.psd.glb'));
  block.drivers.test_vectors[1].weights[0] += 1e-6;
  const result = selfTest(block, 1e-9);
  assert.equal(result.ok, false);
  assert.deepEqual(result.failures.map((x) => x.name), [block.drivers.test_vectors[1].name]);
  assert.ok(Math.abs(result.failures[0].maxError - 1e-6) < 1e-12);
});

test('an unsupported block version is refused with a message naming it', () => {
  const block = structuredClone(goldenBlock('elbow.psd.glb'));
  block.version = 3;
  assert.throws(() => createDriver(block), (e) => e instanceof BlockError && /version 3 is not supported/.test(e.message));
});

test('malformed blocks are refused naming the field', () => {
  const cases = [
    [(b) => { b.drivers.kernel = 'bessel'; }, /unknown drivers\.kernel "bessel"/],
    [(b) => { b.drivers.matrix.pop(); }, /drivers\.matrix must have \d+ rows/],
    [(b) => { b.drivers.features[0][0] = 'x'; }, /drivers\.features\[0\]\[0\] must be a finite number/],
    [(b) => { b.drivers.controls[0].columns = [0, 9]; }, /drivers\.controls\[0\]\.columns/],
    [(b) => { b.drivers.normalize = 'sometimes'; }, /unknown drivers\.normalize/],
    [(b) => { delete b.drivers; }, /no drivers object/],
  ];
  for (const [mutate, pattern] of cases) {
    const block = structuredClone(goldenBlock('elbow.psd.glb'));
    mutate(block);
    assert.throws(() => parseBlock(block), pattern);
  }
});

test('evaluate() and update() agree and the driver starts at rest', () => {
  const driver = createDriver(goldenBlock('morphs.psd.glb'));
  driver.update();
  const rest = driver.testVectors.find((v) => v.name === 'rest');
  assert.deepEqual(Array.from(driver.weights), Array.from(rest.weights));
  const v = driver.testVectors[driver.testVectors.length - 1];
  const out = new Float64Array(driver.weights.length);
  assert.equal(evaluate(driver, v.inputs, out), out);
  for (let m = 0; m < out.length; m++) assert.ok(Math.abs(out[m] - v.weights[m]) <= 1e-9);
  assert.equal(driver.update(), driver.weights); // the same preallocated array each frame
});

// Allocation is measured with V8's sampling heap profiler, counting objects later collected
// too, and attributed to this package's frames: a per-frame allocation (one boxed double is
// 16 bytes) would show as >= 16 bytes per frame; what remains after warm-up is the
// optimising compiler's occasional re-compilation (measured: 0-54 kB per 100,000 frames,
// at most 0.54 bytes a frame), so the bound is 2 bytes a frame.
// The goldens use swing_twist controls; the synthetic block (bench/runtime_js.mjs's) rotvec.
for (const f of ['shoulder.psd.glb', 'elbow.wpsd.glb', 'morphs.psd.glb', 'synthetic 64 x 20']) {
  test(`update() allocates nothing per frame (${f})`, async () => {
    const driver = createDriver(f.startsWith('synthetic') ? syntheticBlock(64, 20, 1) : goldenBlock(f));
    const vectors = f.startsWith('synthetic')
      ? [0, 1, 2].map((k) => ({ inputs: Float64Array.from({ length: 80 }, (_, j) => Math.cos(j + 7 * k)) }))
      : driver.testVectors;
    const frame = (i) => {
      const v = vectors[i % vectors.length].inputs;
      for (let j = 0; j < v.length; j++) driver.inputs[j] = v[j];
      driver.update();
    };
    for (let i = 0; i < 50000; i++) frame(i); // warm up: the optimising compiler unboxes doubles
    const session = new Session();
    session.connect();
    await session.post('HeapProfiler.enable');
    await session.post('HeapProfiler.startSampling', {
      samplingInterval: 32,
      includeObjectsCollectedByMinorGC: true,
      includeObjectsCollectedByMajorGC: true,
    });
    const frames = 100000;
    for (let i = 0; i < frames; i++) frame(i);
    const { profile } = await session.post('HeapProfiler.stopSampling');
    session.disconnect();
    let bytes = 0;
    const walk = (node) => {
      if (node.callFrame.url.endsWith('/runtime/js/index.js')) bytes += node.selfSize;
      node.children.forEach(walk);
    };
    walk(profile.head);
    assert.ok(bytes / frames < 2, `${bytes} bytes allocated by the runtime in ${frames} frames`);
  });
}
