// A psdbake bake loaded into a Babylon.js NullEngine scene (no DOM, no GPU), shared by
// babylon_live.mjs and babylon_graph.mjs: the GLB is rebuilt without images, textures and
// materials (geometry only), then loaded by @babylonjs/loaders and added to the scene.
import fs from 'node:fs';
import { NullEngine, Scene, LoadAssetContainerAsync, Logger, FreeCamera, Vector3 } from '@babylonjs/core';
import '@babylonjs/loaders/glTF/index.js';
import { glbJson } from '../../runtime/js/index.js';

/** {json, scene, container, engine} of the GLB at `file` (json: its glTF JSON as stored). */
export async function loadStripped(file) {
  Logger.LogLevels = Logger.ErrorLogLevel;
  const bytes = fs.readFileSync(file);
  const json = glbJson(bytes);
  const binStart = 20 + bytes.readUInt32LE(12);
  const bin = bytes.subarray(binStart + 8, binStart + 8 + bytes.readUInt32LE(binStart));
  const stripped = structuredClone(json);
  for (const key of ['images', 'textures', 'samplers', 'materials']) delete stripped[key];
  for (const mesh of stripped.meshes || []) for (const p of mesh.primitives) delete p.material;
  let text = Buffer.from(JSON.stringify(stripped));
  text = Buffer.concat([text, Buffer.alloc((4 - (text.length % 4)) % 4, 0x20)]);
  const header = Buffer.alloc(12);
  header.writeUInt32LE(0x46546c67, 0);
  header.writeUInt32LE(2, 4);
  header.writeUInt32LE(12 + 8 + text.length + 8 + bin.length, 8);
  const chunk = (data, type) => { const h = Buffer.alloc(8); h.writeUInt32LE(data.length, 0); h.writeUInt32LE(type, 4); return [h, data]; };
  const glb = Buffer.concat([header, ...chunk(text, 0x4e4f534a), ...chunk(Buffer.from(bin), 0x004e4942)]);
  const engine = new NullEngine();
  const scene = new Scene(engine);
  new FreeCamera('camera', new Vector3(0, 0, -10), scene); // Scene.render needs one
  const container = await LoadAssetContainerAsync(new Uint8Array(glb), scene, { pluginExtension: '.glb' });
  container.addAllToScene();
  return { json, scene, container, engine };
}
