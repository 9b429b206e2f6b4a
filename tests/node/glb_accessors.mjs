// A .glb's JSON and its float accessors (tightly packed FLOAT, no sparse: what psdbake's
// gpu block writes), for the node harnesses.
import fs from 'node:fs';

export function readGlb(file) {
  const bytes = fs.readFileSync(file);
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const jsonLength = view.getUint32(12, true);
  const json = JSON.parse(new TextDecoder().decode(bytes.subarray(20, 20 + jsonLength)));
  const binStart = 20 + jsonLength + 8;
  const size = { SCALAR: 1, VEC2: 2, VEC3: 3, VEC4: 4 };
  function accessor(i) {
    const a = json.accessors[i];
    if (a.componentType !== 5126 || a.sparse || a.bufferView === undefined) throw new Error(`accessor ${i}: not a plain FLOAT accessor`);
    const bv = json.bufferViews[a.bufferView];
    if (bv.byteStride) throw new Error(`accessor ${i}: strided`);
    const start = bytes.byteOffset + binStart + (bv.byteOffset || 0) + (a.byteOffset || 0);
    const copy = bytes.buffer.slice(start, start + 4 * a.count * size[a.type]);
    return new Float32Array(copy);
  }
  return { json, accessor };
}
