// Pose every skinned mesh of a glTF/GLB with three.js (an independent engine) and print the
// skinned vertex positions, for comparison with psdbake.rig.evaluate.
//
// usage: node three_pose.mjs FILE JOBS_JSON
//   JOBS_JSON: [{"clip": <animation index | null for the rest pose>, "times": [t, ...]}, ...]
// Prints one JSON object on stdout:
//   {"meshes": [{"node": n, "mesh": m, "primitive": p, "vertices": V}, ...],
//    "frames": [{"clip": c, "time": t, "positions": [[x0, y0, z0, x1, ...] per mesh]}, ...]}
//
// Space: SkinnedMesh.getVertexPosition = morphed position (morphTargetInfluences) followed by
// applyBoneTransform = bindMatrixInverse * sum_k w_k (bone_k.matrixWorld * boneInverse_k) *
// bindMatrix * v. GLTFLoader binds with an identity bindMatrix, and in three's default
// AttachedBindMode SkinnedMesh.updateMatrixWorld sets bindMatrixInverse = inverse(matrixWorld),
// so the result is in the mesh object's local space; the renderer then applies matrixWorld,
// which cancels it. We apply matrixWorld too, giving world space
// sum_k w_k global(joint_k) IBM_k v: the glTF skinning result with the skinned node's own
// transform ignored, as the spec says (and as psdbake.rig.evaluate.pose_mesh returns).
//
// Node has no DOM: images, textures, samplers and materials are removed from the JSON before
// parsing (they do not affect geometry), and all buffers (.bin files, data: URIs, GLB BIN) are
// merged into one in-memory GLB, so GLTFLoader never loads anything itself (its FileLoader
// needs browser globals such as ProgressEvent).
import fs from 'node:fs';
import path from 'node:path';
import { AnimationMixer, LoopOnce, Vector3 } from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';

function readGltfJson(file) {
  const bytes = fs.readFileSync(file);
  let json;
  let bin = null;
  if (bytes.readUInt32LE(0) === 0x46546c67) { // 'glTF' magic: GLB container
    let offset = 12;
    while (offset + 8 <= bytes.length) {
      const length = bytes.readUInt32LE(offset);
      const type = bytes.readUInt32LE(offset + 4);
      const chunk = bytes.subarray(offset + 8, offset + 8 + length);
      if (type === 0x4e4f534a) json = JSON.parse(chunk.toString('utf8')); // JSON
      else if (type === 0x004e4942) bin = Buffer.from(chunk); // BIN
      offset += 8 + length;
    }
  } else {
    json = JSON.parse(bytes.toString('utf8'));
  }
  // Gather every buffer's bytes and merge them into one GLB BIN chunk (16-byte aligned
  // pieces keep every typed-array view aligned), so the loader needs no FileLoader/fetch.
  const dir = path.dirname(path.resolve(file));
  const pieces = [];
  let total = 0;
  const starts = (json.buffers || []).map((buffer, i) => {
    let data;
    if (buffer.uri === undefined) {
      if (i !== 0 || bin === null) throw new Error(`buffer ${i} has no uri and no GLB BIN chunk`);
      data = bin;
    } else if (buffer.uri.startsWith('data:')) {
      data = Buffer.from(buffer.uri.slice(buffer.uri.indexOf(',') + 1), 'base64');
    } else {
      data = fs.readFileSync(path.resolve(dir, decodeURIComponent(buffer.uri)));
    }
    const start = total;
    const padded = Math.ceil(data.length / 16) * 16;
    pieces.push(data, Buffer.alloc(padded - data.length));
    total += padded;
    return start;
  });
  for (const view of json.bufferViews || []) {
    view.byteOffset = (view.byteOffset || 0) + starts[view.buffer];
    view.buffer = 0;
  }
  json.buffers = total > 0 ? [{ byteLength: total }] : [];
  delete json.images;
  delete json.textures;
  delete json.samplers;
  delete json.materials;
  for (const mesh of json.meshes || []) {
    for (const prim of mesh.primitives || []) delete prim.material;
  }
  const keep = (e) => !e.startsWith('KHR_materials_') && !e.startsWith('KHR_texture_')
    && e !== 'EXT_texture_webp' && e !== 'KHR_texture_basisu';
  if (json.extensionsRequired) json.extensionsRequired = json.extensionsRequired.filter(keep);
  if (json.extensionsUsed) json.extensionsUsed = json.extensionsUsed.filter(keep);
  return { json, bin: Buffer.concat(pieces) };
}

function toGlb(json, bin) {
  let text = Buffer.from(JSON.stringify(json), 'utf8');
  text = Buffer.concat([text, Buffer.alloc((4 - (text.length % 4)) % 4, 0x20)]);
  const chunks = [text, bin];
  const header = Buffer.alloc(12);
  const length = 12 + 8 + text.length + (bin.length ? 8 + bin.length : 0);
  header.writeUInt32LE(0x46546c67, 0);
  header.writeUInt32LE(2, 4);
  header.writeUInt32LE(length, 8);
  const parts = [header];
  chunks.forEach((chunk, i) => {
    if (i === 1 && chunk.length === 0) return;
    const head = Buffer.alloc(8);
    head.writeUInt32LE(chunk.length, 0);
    head.writeUInt32LE(i === 0 ? 0x4e4f534a : 0x004e4942, 4);
    parts.push(head, chunk);
  });
  const out = Buffer.concat(parts);
  return out.buffer.slice(out.byteOffset, out.byteOffset + out.byteLength);
}

async function main() {
  const [file, jobsArg] = process.argv.slice(2);
  if (!file || !jobsArg) {
    console.error('usage: node three_pose.mjs FILE JOBS_JSON');
    process.exit(2);
  }
  const jobs = JSON.parse(jobsArg);
  const { json, bin } = readGltfJson(file);
  const gltf = await new GLTFLoader().parseAsync(toGlb(json, bin), '');
  const scene = gltf.scene;
  // glTF rotations are unit quaternions and psdbake normalizes what it reads; three uses them
  // as stored, so a slightly non-unit key (SimpleSkin: |q| = 1.00023) would otherwise show up
  // as a skinning difference (a non-unit q composes into a scaled matrix). Normalize both the
  // node rotations and the LINEAR/STEP rotation keyframes (three's slerp itself matches the
  // spec's). CUBICSPLINE tracks (in-tangent, value, out-tangent per key) stay as stored: the
  // spec's spline uses the stored values and normalizes the result, as three does.
  scene.traverse((obj) => obj.quaternion.normalize());
  for (const clip of gltf.animations) {
    for (const track of clip.tracks) {
      if (track.ValueTypeName !== 'quaternion') continue;
      if (track.values.length !== 4 * track.times.length) continue; // CUBICSPLINE triplets
      const q = track.values;
      for (let i = 0; i < q.length; i += 4) {
        const n = Math.hypot(q[i], q[i + 1], q[i + 2], q[i + 3]);
        if (n > 0) for (let c = 0; c < 4; c++) q[i + c] /= n;
      }
    }
  }
  const assoc = gltf.parser.associations;

  const skinned = [];
  scene.traverse((obj) => { if (obj.isSkinnedMesh) skinned.push(obj); });
  const meshes = skinned.map((obj) => {
    const a = assoc.get(obj) || {};
    // A multi-primitive mesh is a Group (the node) holding one SkinnedMesh per primitive.
    const nodeOwner = a.nodes !== undefined ? a : (assoc.get(obj.parent) || {});
    return {
      node: nodeOwner.nodes ?? null,
      mesh: a.meshes ?? null,
      primitive: a.primitives ?? 0,
      vertices: obj.geometry.attributes.position.count,
    };
  });

  const mixer = new AnimationMixer(scene);
  const v = new Vector3();
  const frames = [];
  for (const job of jobs) {
    for (const time of job.times) {
      // Fresh action per sample: a finished LoopOnce action pauses, and stopping restores
      // every bound property to its original (rest) value.
      mixer.stopAllAction();
      if (job.clip !== null) {
        const action = mixer.clipAction(gltf.animations[job.clip]);
        action.reset();
        action.setLoop(LoopOnce, 1); // clamp at the end instead of wrapping to t = 0
        action.clampWhenFinished = true;
        action.play();
        mixer.setTime(time);
      }
      scene.updateMatrixWorld(true);
      const positions = skinned.map((obj) => {
        const n = obj.geometry.attributes.position.count;
        const out = new Array(3 * n);
        for (let i = 0; i < n; i++) {
          obj.getVertexPosition(i, v).applyMatrix4(obj.matrixWorld);
          out[3 * i] = v.x;
          out[3 * i + 1] = v.y;
          out[3 * i + 2] = v.z;
        }
        return out;
      });
      frames.push({ clip: job.clip, time, positions });
    }
  }
  process.stdout.write(JSON.stringify({ meshes, frames }));
}

main().catch((err) => {
  console.error(err && err.stack ? err.stack : String(err));
  process.exit(1);
});
