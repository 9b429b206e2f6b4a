// psdbake preview: pose the driver joints by hand, and the live drivers (psdbake-runtime,
// a copy of runtime/js/index.js turned into a classic script by psdbake/app/preview.py)
// evaluate psdbake's correctives at that pose, as an engine does at a pose no clip holds.
//
// Each rotation control gets three sliders: a rotation vector (degrees, about the joint's
// local x, y, z) applied after the clip's (or the rest) rotation, local = local * exp(turn),
// on both meshes; then the baked mesh's psdbake weights are the drivers' at that pose.
(() => {
  'use strict';
  const page = window.psdbakePage;
  const { DATA, state, $ } = page;
  const live = { on: false, driver: null, rotations: [], turns: null, sliders: new Map() };
  const q = new THREE.Quaternion();
  const axis = new THREE.Vector3();

  function nodesOf(model) {
    const map = new Map();
    model.gltf.scene.traverse((obj) => {
      const a = model.gltf.parser.associations.get(obj);
      if (a && a.nodes !== undefined && !map.has(a.nodes)) map.set(a.nodes, obj);
    });
    return map;
  }

  function turn(obj, c) {
    const t = live.turns;
    const angle = Math.hypot(t[3 * c], t[3 * c + 1], t[3 * c + 2]);
    if (angle === 0) return;
    axis.set(t[3 * c], t[3 * c + 1], t[3 * c + 2]).divideScalar(angle);
    obj.quaternion.multiply(q.setFromAxisAngle(axis, angle));
  }

  // hooks.afterPose: after the mixer, before the hand-set weights
  function afterPose(model) {
    if (!live.on || !live.driver) return;
    for (const c of live.rotations) {
      const obj = model.nodes.get(live.driver.controls[c].node);
      if (obj) turn(obj, c);
    }
    if (model !== page.models().baked) return;
    const d = live.driver;
    d.controls.forEach((c, i) => {
      const o = d.inputOffsets[i];
      const obj = c.kind === 2 ? null : model.nodes.get(c.node);
      if (c.kind === 0) d.inputs.set([obj.quaternion.x, obj.quaternion.y, obj.quaternion.z, obj.quaternion.w], o);
      else if (c.kind === 1) d.inputs.set([obj.position.x, obj.position.y, obj.position.z], o);
      else d.inputs[o] = model.meshes[0].morphTargetInfluences[c.target];
    });
    const w = d.update();
    for (const mesh of model.meshes) {
      for (let m = 0; m < w.length; m++) mesh.morphTargetInfluences[DATA.first + m] = w[m];
    }
  }

  function setOn(on) {
    live.on = on;
    $('live').checked = on;
    page.update();
  }

  function build() {
    const box = $('joints');
    for (const c of live.rotations) {
      const name = live.driver.controls[c].name;
      ['x', 'y', 'z'].forEach((label, k) => {
        const row = document.createElement('div');
        row.className = 'slider';
        row.innerHTML = '<span class="name"></span><input type="range" min="-120" max="120" step="0.5" value="0"><span class="value">0</span>';
        row.querySelector('.name').textContent = `${name} ${label}`;
        const input = row.querySelector('input');
        live.sliders.set(3 * c + k, [input, row.querySelector('.value')]);
        input.title = `${name}: turn about local ${label} (degrees)`;
        input.addEventListener('input', () => {
          live.turns[3 * c + k] = THREE.MathUtils.degToRad(Number(input.value));
          row.querySelector('.value').textContent = Number(input.value).toFixed(1);
          setOn(true);
        });
        box.appendChild(row);
      });
    }
    $('live').addEventListener('change', () => setOn($('live').checked));
  }

  function setup(baked, original) {
    const block = ((baked.gltf.parser.json.meshes[DATA.mesh] || {}).extras || {}).psdbake;
    if (!block || block.encoding === 'joints') { $('live-section').hidden = true; return; }
    live.driver = window.psdbakeRuntime.createDriver(block);
    live.rotations = live.driver.controls.map((c, i) => (c.kind === 0 ? i : -1)).filter((i) => i >= 0);
    live.turns = new Float64Array(3 * live.driver.controls.length);
    baked.nodes = nodesOf(baked);
    original.model.nodes = nodesOf(original.model);
    page.hooks.afterPose = afterPose;
    build();
  }

  page.live = {
    setup,
    // test hook: turns in degrees, one [x, y, z] per control (non-rotation entries ignored)
    setTurns(turns) {
      turns.forEach((t, c) => {
        for (let k = 0; k < 3; k++) {
          live.turns[3 * c + k] = THREE.MathUtils.degToRad(t[k]);
          const slider = live.sliders.get(3 * c + k);
          if (slider) { slider[0].value = t[k]; slider[1].textContent = Number(t[k]).toFixed(1); }
        }
      });
      setOn(true);
    },
    off: () => setOn(false),
    selfTest: () => live.driver.selfTest(1e-9),
    inputs: () => Array.from(live.driver.inputs), // the last update's, packed per control
  };
})();
