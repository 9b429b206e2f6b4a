// Test helper: the JSON chunk of a .glb, or a .gltf's JSON (no buffers needed by the drivers).
import fs from 'node:fs';

export function readGltfJson(file) {
  const bytes = fs.readFileSync(file);
  if (bytes.readUInt32LE(0) !== 0x46546c67) return JSON.parse(bytes.toString('utf8'));
  const length = bytes.readUInt32LE(12);
  return JSON.parse(bytes.subarray(20, 20 + length).toString('utf8'));
}
