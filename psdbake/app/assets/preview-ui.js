// psdbake preview: the controls (clip, timeline, curves, sliders, summary) and start-up.
(() => {
  'use strict';
  const page = window.psdbakePage;
  const { DATA, state, $, PALETTE } = page;
  const M = DATA.targets.length;
  const sliders = [];

  const clipData = () => DATA.clips[state.clip];

  function setTime(t) {
    const c = clipData();
    state.time = c ? Math.min(Math.max(t, c.start), c.end) : 0;
    page.update();
  }

  function selectClip(ref) {
    const i = typeof ref === 'number' ? ref : DATA.clips.findIndex((c) => c.name === ref);
    if (i < 0 || i >= DATA.clips.length) throw new Error(`no clip ${ref}`);
    state.clip = i;
    $('clip').value = String(i);
    const c = clipData();
    $('scrub').min = c.start;
    $('scrub').max = c.end;
    setTime(c.start);
  }

  // ------------------------------------------------------------------ curves panel
  function drawCurves() {
    const canvas = $('curves');
    const ctx = canvas.getContext('2d');
    const w = canvas.width;
    const h = canvas.height;
    ctx.clearRect(0, 0, w, h);
    const c = clipData();
    if (!c) return;
    let lo = 0;
    let hi = 1;
    for (const curve of c.curves) for (const v of curve.values) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
    const pad = { l: 36, r: 10, t: 8, b: 18 };
    const x = (t) => pad.l + (w - pad.l - pad.r) * (c.end > c.start ? (t - c.start) / (c.end - c.start) : 0);
    const y = (v) => h - pad.b - (h - pad.t - pad.b) * (v - lo) / (hi - lo);
    ctx.strokeStyle = '#ccc';
    ctx.fillStyle = '#666';
    ctx.font = '10px system-ui, sans-serif';
    const marks = [0, 1, ...[lo, hi].filter((v) => Math.min(Math.abs(v), Math.abs(v - 1)) > 0.08 * (hi - lo))];
    for (const v of marks) {
      ctx.beginPath(); ctx.moveTo(pad.l, y(v)); ctx.lineTo(w - pad.r, y(v)); ctx.stroke();
      ctx.fillText(v.toFixed(2), 2, y(v) + 3);
    }
    ctx.fillText(`${c.start.toFixed(2)} s`, pad.l, h - 4);
    ctx.fillText(`${c.end.toFixed(2)} s`, w - pad.r - 40, h - 4);
    c.curves.forEach((curve, m) => {
      ctx.strokeStyle = PALETTE[m % PALETTE.length];
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      curve.times.forEach((t, k) => (k ? ctx.lineTo(x(t), y(curve.values[k])) : ctx.moveTo(x(t), y(curve.values[k]))));
      ctx.stroke();
    });
    ctx.strokeStyle = '#000';
    ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(x(state.time), pad.t); ctx.lineTo(x(state.time), h - pad.b); ctx.stroke();
    canvas.dataset.cursorX = x(state.time).toFixed(1);
  }

  function seekFromCurves(e) {
    const c = clipData();
    const rect = $('curves').getBoundingClientRect();
    const s = (e.clientX - rect.left - 36) / Math.max(rect.width - 46, 1);
    setTime(c.start + s * (c.end - c.start));
  }

  // ------------------------------------------------------------------ sidebar
  function buildSliders() {
    DATA.targets.forEach((name, m) => {
      const row = document.createElement('div');
      row.className = 'slider';
      row.innerHTML = '<span class="swatch"></span><span class="name"></span>'
        + '<input type="range" min="-0.5" max="1.5" step="0.001" value="0"><span class="value"></span>';
      row.querySelector('.swatch').style.background = PALETTE[m % PALETTE.length];
      row.querySelector('.name').textContent = name;
      const input = row.querySelector('input');
      input.title = name;
      input.addEventListener('input', () => {
        if (!state.hand) {
          state.manual.set(state.weights);
          state.hand = true;
          $('hand').checked = true;
        }
        state.manual[m] = Number(input.value);
        page.update();
      });
      $('sliders').appendChild(row);
      sliders.push([input, row.querySelector('.value')]);
    });
  }

  function syncControls() {
    sliders.forEach(([input, label], m) => {
      const w = state.weights[m];
      if (!state.hand) input.value = w;
      label.textContent = (Math.abs(w) < 5e-4 ? 0 : w).toFixed(3);
    });
    $('scrub').value = state.time;
    $('time').textContent = `${state.time.toFixed(3)} s`;
    drawCurves();
  }

  function table(id, rows, head) {
    const t = $(id);
    t.innerHTML = '';
    if (head) {
      const tr = t.insertRow();
      for (const h of head) { const th = document.createElement('th'); th.textContent = h; tr.appendChild(th); }
    }
    for (const row of rows) {
      const tr = t.insertRow();
      row.forEach((cell, i) => {
        const td = tr.insertCell();
        td.textContent = cell;
        if (head && i > 0) td.className = 'num';
      });
    }
  }

  function buildSummary() {
    table('summary', DATA.summary);
    const e = DATA.clipErrors;
    if (e) table('clip-errors', e.rows, ['clip', 'keys', 'max error', 'of tolerance']);
    else table('clip-errors', [['error per clip: pass --report R.json to psdbake preview']]);
  }

  // ------------------------------------------------------------------ loop and start
  function loop(now) {
    if (state.playing) {
      const c = clipData();
      let t = state.time + (now - state.last) / 1000;
      if (t > c.end) t = c.start + (t - c.end) % Math.max(c.end - c.start, 1e-6);
      state.time = t;
      page.update();
    }
    state.last = now;
    page.resize();
    if (state.dirty) {
      page.placeLabels();
      page.renderer.render(page.scene, page.camera);
      state.dirty = false;
    }
    requestAnimationFrame(loop);
  }

  function setPlaying(on) {
    state.playing = on && DATA.clips.length > 0;
    state.last = performance.now();
    $('play').textContent = state.playing ? 'pause' : 'play';
  }

  function wire() {
    DATA.clips.forEach((c, i) => {
      const o = document.createElement('option');
      o.value = String(i);
      o.textContent = `${c.name} (${(c.end - c.start).toFixed(2)} s)`;
      $('clip').appendChild(o);
    });
    $('clip').addEventListener('change', () => selectClip(Number($('clip').value)));
    $('play').addEventListener('click', () => setPlaying(!state.playing));
    $('scrub').addEventListener('input', () => { setPlaying(false); setTime(Number($('scrub').value)); });
    $('curves').addEventListener('pointerdown', (e) => { setPlaying(false); seekFromCurves(e); });
    $('hand').addEventListener('change', () => {
      state.hand = $('hand').checked;
      if (state.hand) state.manual.set(state.weights);
      page.update();
    });
    $('colour').addEventListener('change', () => { state.colour = $('colour').checked; page.update(); });
    for (const radio of document.querySelectorAll('input[name=layout]')) {
      radio.addEventListener('change', () => { state.layout = radio.value; page.frame(state.bounds); });
    }
    page.orbit($('scene'));
  }

  async function start() {
    const baked = await page.loadModel('glb-baked', 'baked');
    const second = $('glb-original').textContent.trim() ? 'glb-original' : 'glb-baked';
    const original = { model: await page.loadModel(second, 'original'), zeroBake: second === 'glb-baked',
      label: DATA.original ? `LBS (${DATA.original})` : 'LBS (psdbake targets at 0)' };
    for (const mesh of baked.meshes) {
      const n = mesh.geometry.attributes.position.count;
      mesh.geometry.setAttribute('color', new THREE.Float32BufferAttribute(new Float32Array(3 * n), 3));
      mesh.material = new THREE.MeshStandardMaterial({ vertexColors: true, roughness: 0.8, side: THREE.DoubleSide });
    }
    for (const mesh of original.model.meshes) {
      mesh.material = new THREE.MeshStandardMaterial({ color: 0xaeb4bc, roughness: 0.8, side: THREE.DoubleSide });
    }
    page.scene.add(baked.holder, original.model.holder);
    page.setModels(baked, original);
    baked.scale = page.correctiveScale();
    page.drawRamp();
    page.hooks.afterUpdate = syncControls;
    page.live.setup(baked, original);
    buildSliders();
    buildSummary();
    wire();
    state.bounds = page.motionBounds(); // before any offset: holders are at the origin
    page.resize();
    page.frame(state.bounds);
    if (DATA.clips.length) selectClip(0);
    requestAnimationFrame(loop);
  }

  const ready = start();
  ready.catch((err) => page.fail(`psdbake preview: ${err && err.stack ? err.stack : err}`));
  window.psdbake = {
    ready,
    clips: () => DATA.clips.map((c) => c.name),
    selectClip: (ref) => selectClip(ref),
    seek: (t) => { setPlaying(false); setTime(t); return state.time; },
    play: () => setPlaying(true),
    pause: () => { setPlaying(false); return state.time; },
    time: () => state.time,
    positions: (which) => { const m = page.models(); return page.positions(which === 'original' ? m.original.model : m.baked); },
    weights: () => Array.from(state.weights),
    magnitudes: () => page.models().baked.meshes.flatMap((mesh) => Array.from(page.magnitudes(mesh))),
    handPose: (values) => { state.hand = true; $('hand').checked = true; state.manual.set(values); page.update(); },
    liveTurns: (turns) => { page.live.setTurns(turns); return Array.from(state.weights); },
    liveOff: () => page.live.off(),
    liveSelfTest: () => page.live.selfTest(),
    liveInputs: () => page.live.inputs(),
  };
})();
