// three.js adapter of psdbake's live drivers. Imports nothing from three.js: it works on
// the objects GLTFLoader returns.
//
//   import { attach } from 'psdbake-runtime/three';
//   const gltf = await new GLTFLoader().loadAsync(url);
//   const live = attach(gltf);               // finds every psdbake mesh of the file
//   // each frame:
//   mixer.update(dt);                        // clips, cross-fades, then IK / procedural
//   live.update();                           // psdbake's morph weights from the live pose
//
// update() reads the local quaternion / position of each control node (and the mesh's own
// morph weights for scalar controls) and writes the weights of psdbake's targets into
// morphTargetInfluences of every primitive of every instance of the mesh, overriding what
// the baked weights channels put there; the other morph targets are left alone. Run it after
// AnimationMixer.update (and after IK), before rendering. Allocation-free per frame.
//
// glTF elements are found through GLTFLoader's parser.associations (object -> {nodes,
// meshes, primitives}); for a clone of gltf.scene (SkeletonUtils.clone), pass
// {root: clone}: objects without associations are then matched by node name (as
// GLTFLoader sanitises it) and mesh primitives by their node.
import { createDriver, findBlocks, WpsdRows } from './index.js';

// three's PropertyBinding.sanitizeNodeName: whitespace -> '_', reserved characters removed
function sanitizeNodeName(name) {
  return name.replace(/\s/g, '_').replace(/[[\]./:]/g, '');
}

function indexScene(gltf, root) {
  const associations = gltf.parser && gltf.parser.associations;
  const json = gltf.parser.json;
  const nodes = new Map(); // glTF node index -> Object3D
  const meshes = new Map(); // glTF mesh index -> [Mesh with morphTargetInfluences]
  const byName = new Map();
  root.traverse((obj) => {
    if (obj.name && !byName.has(obj.name)) byName.set(obj.name, obj);
    const a = associations ? associations.get(obj) : undefined;
    if (!a) return;
    if (a.nodes !== undefined && !nodes.has(a.nodes)) nodes.set(a.nodes, obj);
    if (a.meshes !== undefined && obj.morphTargetInfluences) {
      if (!meshes.has(a.meshes)) meshes.set(a.meshes, []);
      meshes.get(a.meshes).push(obj);
    }
  });
  // a clone: no associations; match nodes by name, and meshes through the nodes using them
  (json.nodes || []).forEach((def, i) => {
    if (nodes.has(i) || typeof def.name !== 'string') return;
    const obj = byName.get(sanitizeNodeName(def.name));
    if (!obj) return;
    nodes.set(i, obj);
    if (def.mesh !== undefined && !meshes.has(def.mesh)) {
      const found = [];
      obj.traverse((o) => { if (o.morphTargetInfluences && (o === obj || o.parent === obj)) found.push(o); });
      if (found.length) meshes.set(def.mesh, found);
    }
  });
  return { nodes, meshes };
}

// the control nodes' local pose (and a scalar control's morph weight) into driver.inputs
function readInputs(driver, sources) {
  const inputs = driver.inputs;
  const offsets = driver.inputOffsets;
  const controls = driver.controls;
  for (let i = 0; i < controls.length; i++) {
    const c = controls[i];
    const s = sources[i];
    const o = offsets[i];
    if (c.kind === 0) { inputs[o] = s.x; inputs[o + 1] = s.y; inputs[o + 2] = s.z; inputs[o + 3] = s.w; }
    else if (c.kind === 1) { inputs[o] = s.x; inputs[o + 1] = s.y; inputs[o + 2] = s.z; }
    else inputs[o] = s[c.target];
  }
}

function controlSources(driver, objects, nodes) {
  return driver.controls.map((c) => {
    if (c.kind === 2) return objects[0].morphTargetInfluences;
    const obj = nodes.get(c.node);
    if (!obj) throw new Error(`psdbake drivers: control ${c.name}: node ${c.node} (${c.nodeName}) is not in the scene`);
    return c.kind === 0 ? obj.quaternion : obj.position;
  });
}

/**
 * Drive psdbake's morph targets of `gltf` (GLTFLoader's result) from the live pose.
 * options.root: the scene to drive (default gltf.scene). Returns {drivers, update(),
 * selfTest(tolerance)}; drivers: [{mesh, driver, objects}] (one per psdbake mesh).
 */
export function attach(gltf, options = {}) {
  const root = options.root || gltf.scene;
  const { nodes, meshes } = indexScene(gltf, root);
  const bindings = [];
  for (const { mesh, block } of findBlocks(gltf.parser.json)) {
    if (block.encoding === 'joints') continue; // helper-joint bakes have no targets
    const driver = createDriver(block);
    const objects = meshes.get(mesh) || [];
    if (!objects.length) throw new Error(`psdbake drivers: mesh ${mesh} is not in the scene`);
    const sources = controlSources(driver, objects, nodes);
    bindings.push({ mesh, driver, objects, sources, first: driver.targets.first });
  }

  function update() {
    for (let b = 0; b < bindings.length; b++) {
      const { driver, sources, objects, first } = bindings[b];
      readInputs(driver, sources);
      const w = driver.update();
      for (let j = 0; j < objects.length; j++) {
        const influences = objects[j].morphTargetInfluences;
        for (let m = 0; m < w.length; m++) influences[first + m] = w[m];
      }
    }
  }

  function selfTest(tolerance = 1e-9) {
    return bindings.map(({ mesh, driver }) => ({ mesh, ...driver.selfTest(tolerance) }));
  }

  return { drivers: bindings.map(({ mesh, driver, objects }) => ({ mesh, driver, objects })), update, selfTest };
}

// ------------------------------------------------------------------ exact WPSD on the GPU
//
//   import * as THREE from 'three';
//   import { attachGpu } from 'psdbake-runtime/three';
//   const live = await attachGpu(gltf, THREE);   // bakes with output.live: gpu
//   // each frame: mixer.update(dt); IK; live.update(); renderer.render(...)
//
// Per frame the CPU computes the U x N row table (WpsdRows, index.js) from the control
// nodes' pose and uploads it (one R32F texture); the vertex stage of each primitive's
// material (onBeforeCompile; any built-in material with skinning) adds
// sum_k c_{u(i),k} d_ik to the position and the normal before skinning, with the posed
// bound of psdbake (solver.bound) from the vertex's own skin matrix (its limit b_i times
// the row's multiple between the examples, gpu.between_factor: the U texels after the
// table; deep between them at most max(G l_i, R b_i), gpu.length_factor / length_floor,
// l_i the same row sum over the lengths accessor, n_u the next U texels). psdbake's baked targets are set to weight 0 (the shader replaces them); other
// morph targets play.

/** Texels per row of psdbake's data textures (at most 4096 wide everywhere WebGL2 runs). */
export const TEXTURE_WIDTH = 4096;

const GPU_PARS = `
uniform highp sampler2D psdPos;
uniform highp sampler2D psdNrm;
uniform highp sampler2D psdVertex;
uniform highp sampler2D psdRows;
uniform highp sampler2D psdLen;
uniform vec2 psdLengthRule;
uniform int psdOffset;
ivec2 psdAt(int t) { return ivec2(t % PSD_W, t / PSD_W); }
`;

// after skinbase_vertex (boneMat* known), before skinnormal_vertex (objectNormal skinned)
const GPU_SUM = `
vec3 psdDelta = vec3(0.0);
vec3 psdDn = vec3(0.0);
float psdL = 0.0; // sum_k c_ik b_ik: the examples' posed lengths interpolated (PSD_LENGTHS)
{
  int vid = gl_VertexID + psdOffset;
  vec2 vr = texelFetch(psdVertex, psdAt(vid), 0).xy;
  int row = int(vr.x + 0.5) * PSD_N;
  int t = vid * PSD_K;
  for (int j = 0; j < PSD_K; j++) { // the stored examples: all but the rest one (PSD_REST)
    float ck = texelFetch(psdRows, psdAt(row + j + (j >= PSD_REST ? 1 : 0)), 0).r;
    if (ck == 0.0) continue;
    vec4 a = texelFetch(psdPos, psdAt(t + j), 0);
    psdDelta += ck * a.xyz;
    #ifdef PSD_LENGTHS
    psdL += ck * texelFetch(psdLen, psdAt(t + j), 0).r;
    #endif
    #ifdef PSD_NORMALS
    psdDn += ck * vec3(a.w, texelFetch(psdNrm, psdAt(t + j), 0).xy);
    #endif
  }
  #ifdef PSD_BOUND
  if (vr.y > 0.0) {
    mat4 psdSkin = skinWeight.x * boneMatX + skinWeight.y * boneMatY + skinWeight.z * boneMatZ + skinWeight.w * boneMatW;
    float psdLimit = vr.y;
    #ifdef PSD_BETWEEN
    // looser between the examples: the row's multiple, after the U x N table (WpsdRows)
    psdLimit *= texelFetch(psdRows, psdAt(PSD_SCALES + int(vr.x + 0.5)), 0).r;
    #ifdef PSD_LENGTHS
    // deep between them at most max(G l_i, R b_i): psdbake.psd.bound.between_limit
    float psdShare = texelFetch(psdRows, psdAt(PSD_SHARES + int(vr.x + 0.5)), 0).r;
    float psdRule = max(psdLengthRule.x * psdL, psdLengthRule.y * vr.y);
    psdLimit += psdShare * min(psdRule - psdLimit, 0.0);
    #endif
    #endif
    float s = length(mat3(psdSkin) * mat3(bindMatrix) * psdDelta) / psdLimit;
    float d = s - 1.0;
    float m = d <= 0.0 ? 1.0 : (d < 0.1 ? 1.0 + d * d / 0.2 : s - 0.05);
    psdDelta /= m;
    psdDn /= m;
  }
  #endif
}
#ifdef PSD_NORMALS
objectNormal += psdDn;
#endif
`;

// `data` Float32Array (FloatType) or Uint16Array of half floats (HalfFloatType)
function floatTexture(THREE, data, channels, count) {
  const width = TEXTURE_WIDTH;
  const height = Math.max(1, Math.ceil(count / width));
  const half = data instanceof Uint16Array;
  const padded = half ? new Uint16Array(width * height * channels) : new Float32Array(width * height * channels);
  padded.set(data.subarray(0, Math.min(data.length, padded.length)));
  const format = [null, THREE.RedFormat, THREE.RGFormat, null, THREE.RGBAFormat][channels];
  const tex = new THREE.DataTexture(padded, width, height, format, half ? THREE.HalfFloatType : THREE.FloatType);
  tex.minFilter = THREE.NearestFilter;
  tex.magFilter = THREE.NearestFilter;
  tex.generateMipmaps = false;
  tex.needsUpdate = true;
  return tex;
}

// The accessor of the gpu block's `key`: its name is the reference, the index a hint (a
// tool that rewrote the file, gltf-transform, may have renumbered the accessors).
function gpuAccessor(json, mesh, gpu, key) {
  const name = (gpu.names && gpu.names[key]) || `psdbake_gpu_${key}`;
  const acc = gpu.accessors;
  const all = json.accessors || [];
  if (all[acc[key]] && all[acc[key]].name === name) return acc[key];
  const found = all.flatMap((a, i) => (a.name === name ? [i] : []));
  if (found.length !== 1) throw new Error(`psdbake gpu: mesh ${mesh}: ${found.length ? 'several accessors are' : 'no accessor is'} named ${name} (another tool removed or copied psdbake's ${key} data): re-bake with output.live: gpu`);
  return found[0];
}

/** Patch `material` (a clone per primitive: its offset is its own) for psdbake's GPU WPSD. */
export function patchMaterial(material, uniforms, defines) {
  const previous = material.onBeforeCompile;
  material.onBeforeCompile = (shader, renderer) => {
    if (previous) previous.call(material, shader, renderer);
    Object.assign(shader.uniforms, uniforms);
    shader.defines = { ...(shader.defines || {}), ...defines };
    shader.vertexShader = shader.vertexShader
      .replace('#include <common>', `#include <common>\n${GPU_PARS}`)
      .replace('#include <skinbase_vertex>', `#include <skinbase_vertex>\n${GPU_SUM}`)
      .replace('#include <morphtarget_vertex>', '#include <morphtarget_vertex>\ntransformed += psdDelta;');
  };
  const key = `psdbake-gpu:${Object.entries(defines).map(([k, v]) => `${k}=${v}`).join(',')}`;
  const previousKey = material.customProgramCacheKey.bind(material);
  material.customProgramCacheKey = () => `${previousKey()}|${key}`;
  material.needsUpdate = true;
  return material;
}

/**
 * Exact live WPSD of `gltf`'s psdbake meshes baked with `output.live: gpu`, drawn by
 * three's own skinned materials. `THREE`: the three.js module (this file imports nothing
 * from it). options.root: a part of gltf.scene to drive (objects are matched through
 * GLTFLoader's associations only: a SkeletonUtils.clone is not matched yet). Returns
 * {bindings, update(), dispose()}; call
 * update() each frame after AnimationMixer.update (and IK), before rendering. Meshes
 * without a gpu section are left to attach().
 */
export async function attachGpu(gltf, THREE, options = {}) {
  const root = options.root || gltf.scene;
  const { nodes } = indexScene(gltf, root);
  const json = gltf.parser.json;
  const associations = gltf.parser.associations;
  const bindings = [];
  for (const { mesh, block } of findBlocks(json)) {
    if (!block.gpu) continue;
    const driver = createDriver(block);
    const acc = block.gpu.accessors;
    const get = async (key) => (await gltf.parser.getDependency('accessor', gpuAccessor(json, mesh, block.gpu, key))).array;
    const rows = new WpsdRows(driver, block, await get('rows'));
    const vertex = await get('vertex');
    const positions = await get('positions');
    const normals = acc.normals !== undefined ? await get('normals') : null;
    const lengths = rows.lengths ? await get('lengths') : null;
    const { N, K, U } = rows;
    const V = block.gpu.vertex_count;
    if (positions.length !== 3 * V * K) throw new Error(`psdbake gpu: mesh ${mesh}: ${positions.length / 3} position entries, not ${V} x ${K}`);
    // d_ik and the normal's x in one RGBA32F texel, the normal's y, z in an RG16F one
    // (half floats: 4.9e-4 relative, ~0.01 deg on a normal; 20 bytes a vertex and example)
    const toHalf = THREE.DataUtils.toHalfFloat;
    const pos4 = new Float32Array(V * K * 4);
    const nrm2 = new Uint16Array(normals ? V * K * 2 : 2);
    for (let t = 0; t < V * K; t++) {
      pos4[4 * t] = positions[3 * t]; pos4[4 * t + 1] = positions[3 * t + 1]; pos4[4 * t + 2] = positions[3 * t + 2];
      if (normals) { pos4[4 * t + 3] = normals[3 * t]; nrm2[2 * t] = toHalf(normals[3 * t + 1]); nrm2[2 * t + 1] = toHalf(normals[3 * t + 2]); }
    }
    const textures = {
      psdPos: floatTexture(THREE, pos4, 4, V * K),
      psdNrm: floatTexture(THREE, nrm2, 2, normals ? V * K : 1),
      psdVertex: floatTexture(THREE, vertex, 2, V),
      psdRows: floatTexture(THREE, new Float32Array(rows.table32.length), 1, rows.table32.length),
      psdLen: lengths ? floatTexture(THREE, lengths, 1, V * K) : floatTexture(THREE, new Float32Array(1), 1, 1),
    };
    if (lengths && lengths.length !== V * K) throw new Error(`psdbake gpu: mesh ${mesh}: ${lengths.length} length entries, not ${V} x ${K}`);
    const defines = { PSD_N: N, PSD_K: K, PSD_REST: rows.rest >= 0 ? rows.rest : K, PSD_W: TEXTURE_WIDTH };
    if (normals) defines.PSD_NORMALS = 1;
    if (block.gpu.bound) defines.PSD_BOUND = 1;
    if (rows.between) defines.PSD_BETWEEN = 1;
    if (rows.between) defines.PSD_SCALES = U * N; // the rows' limit multiples start here
    if (rows.lengths) defines.PSD_LENGTHS = 1;
    if (rows.lengths) defines.PSD_SHARES = U * N + U; // the rows' between shares start here
    // each primitive's first vertex in the mesh's order (primitives concatenated)
    const offsets = [];
    let total = 0;
    for (const prim of json.meshes[mesh].primitives) { offsets.push(total); total += json.accessors[prim.attributes.POSITION].count; }
    if (total !== V) throw new Error(`psdbake gpu: mesh ${mesh} has ${total} vertices, the gpu block ${V}`);
    const objects = [];
    root.traverse((obj) => {
      const a = associations.get(obj);
      if (!obj.isSkinnedMesh || !a || a.meshes !== mesh || a.primitives === undefined) return;
      const rule = rows.lengths ? [rows.lengths[0], rows.lengths[1]] : [0, 0];
      const uniforms = { psdOffset: { value: offsets[a.primitives] }, psdLengthRule: { value: new THREE.Vector2(rule[0], rule[1]) } };
      for (const [k, tex] of Object.entries(textures)) uniforms[k] = { value: tex };
      obj.material = patchMaterial(obj.material.clone(), uniforms, defines);
      obj.userData.psdbakeGpu = { uniforms, defines }; // for other materials of this object
      objects.push(obj);
    });
    if (!objects.length) throw new Error(`psdbake gpu: mesh ${mesh} has no skinned primitive in the scene`);
    const sources = controlSources(driver, objects, nodes);
    const first = block.targets.first;
    const count = block.targets.count;
    bindings.push({ mesh, driver, rows, objects, sources, first, count, textures, defines });
  }

  function update() {
    for (let b = 0; b < bindings.length; b++) {
      const { driver, rows, objects, sources, first, count, textures } = bindings[b];
      readInputs(driver, sources);
      rows.update();
      textures.psdRows.image.data.set(rows.table32);
      textures.psdRows.needsUpdate = true;
      for (let j = 0; j < objects.length; j++) {
        const influences = objects[j].morphTargetInfluences;
        if (influences) for (let m = first; m < first + count; m++) influences[m] = 0;
      }
    }
  }

  function dispose() {
    for (const b of bindings) for (const tex of Object.values(b.textures)) tex.dispose();
  }

  return { bindings, update, dispose };
}
