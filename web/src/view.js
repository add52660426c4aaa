// The 3D view of a fit (issue 22, item 3), bundled with three.js by web/build into
// web/dist/view.js (one classic script, no module loading, so that it also runs
// inline in a report opened from file://).
//
// Every element `<div class="view3d" data-scene="URL">` (or with `data-scene-inline="ID"`,
// the id of a `<script type="application/octet-stream">` holding the scene in base64)
// becomes a view: the scene (src/plot/view.rs, `WFV1`) is read into typed arrays; points
// coloured by deviation, residual or view on the plots' RdBu scale with a symmetric,
// adjustable range; the nominal CAD and the fitted part as toggled meshes; the effect regions
// as named boxes; orbit, pan, zoom, the six axis views, isometric and reset; a click on a
// point shows its coordinates, deviation, residual and view. CAD frame, mm, Z up.
//
// For tests, each view's element gets `data-ready="1"`, `data-load-ms` (reading the scene to
// the first frame) and `data-points`, and `window.warpfitViews` lists the views.

import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';

const VIEWS = {
  '+X': [1, 0, 0], '-X': [-1, 0, 0], '+Y': [0, 1, 0], '-Y': [0, -1, 0],
  '+Z': [0, 0, 1], '-Z': [0, 0, -1], iso: [1, -1, 1],
};
const VIEW_COLOURS = [
  [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40],
  [148, 103, 189], [140, 86, 75], [227, 119, 194], [127, 127, 127],
];

// The scene's bytes: header and arrays by name.
export function decode(buffer) {
  const bytes = new Uint8Array(buffer);
  const magic = String.fromCharCode(...bytes.subarray(0, 4));
  if (magic !== 'WFV1') throw new Error('not a warpfit 3D view scene');
  const len = new DataView(buffer).getUint32(4, true);
  const header = JSON.parse(new TextDecoder().decode(bytes.subarray(8, 8 + len)));
  const arrays = {};
  let at = 8 + len;
  for (const a of header.arrays) {
    const Type = { f32: Float32Array, u32: Uint32Array, u8: Uint8Array }[a.type];
    arrays[a.name] = new Type(buffer, at, a.count);
    at += a.count * Type.BYTES_PER_ELEMENT;
    at = Math.ceil(at / 4) * 4;
  }
  return { header, arrays };
}

// The RdBu colour of t in [-1, 1], linear between the stops (as src/plot/colour.rs).
function diverging(stops, t) {
  const x = (Math.max(-1, Math.min(1, t)) + 1) * 0.5 * (stops.length - 1);
  const i = Math.min(Math.floor(x), stops.length - 2);
  const f = x - i;
  return [0, 1, 2].map((k) => (stops[i][k] + f * (stops[i + 1][k] - stops[i][k])) / 255);
}

function el(tag, attrs = {}, text = '') {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text) e.textContent = text;
  return e;
}

const fmt = (v, digits = 4) => (Number.isFinite(v) ? v.toFixed(digits) : '–');

class View {
  constructor(root, scene) {
    this.root = root;
    this.header = scene.header;
    this.arrays = scene.arrays;
    this.mode = 'deviation';
    this.range = this.header.clip.deviation;
    this.buildDom();
    this.buildScene();
    this.recolour();
    this.home();
  }

  buildDom() {
    const r = this.root;
    r.textContent = '';
    this.canvasBox = el('div', { class: 'view3d-canvas' });
    const bar = el('div', { class: 'view3d-tools' });
    this.modeSelect = el('select', { 'aria-label': 'colour by', class: 'view3d-mode' });
    for (const [v, t] of [['deviation', 'deviation from the nominal'], ['residual', 'residual after the fit'], ['view', 'view']]) {
      this.modeSelect.append(el('option', { value: v }, t));
    }
    this.modeSelect.addEventListener('change', () => {
      this.mode = this.modeSelect.value;
      if (this.mode !== 'view') this.range = this.header.clip[this.mode];
      this.recolour();
    });
    this.rangeInput = el('input', { type: 'number', min: '0', step: 'any', class: 'view3d-range', 'aria-label': 'colour range, mm' });
    this.rangeInput.addEventListener('change', () => {
      const v = Number(this.rangeInput.value);
      if (v > 0) { this.range = v; this.recolour(); }
    });
    bar.append('colour by ', this.modeSelect, ' ± ', this.rangeInput, ' mm ');
    this.toggles = {};
    for (const m of this.header.meshes) {
      const box = el('input', { type: 'checkbox', class: `view3d-show-${m.name}` });
      box.checked = m.name === 'nominal';
      box.addEventListener('change', () => { this.meshes[m.name].visible = box.checked; this.render(); });
      const label = el('label');
      label.append(box, m.name === 'nominal' ? ' nominal CAD ' : ' fitted part ');
      bar.append(label);
      this.toggles[m.name] = box;
    }
    const regions = el('input', { type: 'checkbox', class: 'view3d-show-regions' });
    regions.checked = true;
    regions.addEventListener('change', () => { this.regionGroup.visible = regions.checked; this.render(); });
    const rl = el('label');
    rl.append(regions, ' regions ');
    bar.append(rl);
    for (const name of Object.keys(VIEWS)) {
      const b = el('button', { type: 'button', 'data-view': name }, name);
      b.addEventListener('click', () => this.look(VIEWS[name]));
      bar.append(b);
    }
    const reset = el('button', { type: 'button', 'data-view': 'reset' }, 'reset');
    reset.addEventListener('click', () => this.home());
    bar.append(reset);
    this.colourBar = el('div', { class: 'view3d-colourbar' });
    this.pickBox = el('div', { class: 'view3d-pick', 'aria-live': 'polite' }, 'click a point to read it');
    this.labels = el('div', { class: 'view3d-labels' });
    this.canvasBox.append(this.labels);
    r.append(bar, this.canvasBox, this.colourBar, this.pickBox);
  }

  buildScene() {
    const { header, arrays } = this;
    const width = this.canvasBox.clientWidth || 800;
    const height = Math.round(width * 0.6);
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.renderer.setSize(width, height);
    this.renderer.setClearColor(0xffffff);
    // the colours are the plots' sRGB bytes: drawn as they are, not converted from linear
    this.renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
    this.canvasBox.prepend(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.add(new THREE.AmbientLight(0xffffff, 0.6));
    const sun = new THREE.DirectionalLight(0xffffff, 0.9);
    sun.position.set(1, -1, 2);
    this.scene.add(sun);
    // the bounding box of everything shown
    this.box = new THREE.Box3();
    const grow = (pos) => {
      for (let i = 0; i < pos.length; i += 3) this.box.expandByPoint(new THREE.Vector3(pos[i], pos[i + 1], pos[i + 2]));
    };
    // framed on the nominal part (outliers far off would shrink it to a dot)
    grow(arrays['nominal.position']);
    this.centre = this.box.getCenter(new THREE.Vector3());
    this.size = this.box.getSize(new THREE.Vector3()).length() || 1;
    this.camera = new THREE.PerspectiveCamera(35, width / height, this.size / 1000, this.size * 20);
    this.camera.up.set(0, 0, 1);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.addEventListener('change', () => this.render());
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(arrays['points.position'], 3));
    this.colours = new Float32Array(header.points * 3);
    geometry.setAttribute('color', new THREE.BufferAttribute(this.colours, 3));
    this.points = new THREE.Points(geometry, new THREE.PointsMaterial({ size: 2, sizeAttenuation: false, vertexColors: true }));
    this.scene.add(this.points);
    this.meshes = {};
    for (const m of header.meshes) {
      const g = new THREE.BufferGeometry();
      g.setAttribute('position', new THREE.BufferAttribute(arrays[`${m.name}.position`], 3));
      g.setIndex(new THREE.BufferAttribute(arrays[`${m.name}.index`], 1));
      g.computeVertexNormals();
      let mesh;
      if (m.name === 'nominal') {
        // its edges over faint faces, so that the points' colours stay readable
        mesh = new THREE.Group();
        mesh.add(new THREE.Mesh(g, new THREE.MeshLambertMaterial({ color: 0x9aa4ae, transparent: true, opacity: 0.08, depthWrite: false, side: THREE.DoubleSide })));
        mesh.add(new THREE.LineSegments(new THREE.EdgesGeometry(g, 30), new THREE.LineBasicMaterial({ color: 0x555555 })));
      } else {
        mesh = new THREE.Mesh(g, new THREE.MeshLambertMaterial({ color: 0xd9a441, transparent: true, opacity: 0.55, depthWrite: false, side: THREE.DoubleSide }));
      }
      mesh.visible = m.name === 'nominal';
      this.meshes[m.name] = mesh;
      this.scene.add(mesh);
    }
    this.regionGroup = new THREE.Group();
    this.regionLabels = [];
    for (const reg of header.regions) {
      const min = new THREE.Vector3(...reg.min);
      const max = new THREE.Vector3(...reg.max);
      this.regionGroup.add(new THREE.Box3Helper(new THREE.Box3(min, max), 0x333333));
      const label = el('span', { class: 'view3d-label' }, `${reg.name} (${reg.effect})`);
      this.labels.append(label);
      this.regionLabels.push({ label, at: new THREE.Vector3(min.x, min.y, max.z) });
    }
    this.scene.add(this.regionGroup);
    this.marker = new THREE.Mesh(new THREE.SphereGeometry(this.size / 300, 12, 8), new THREE.MeshBasicMaterial({ color: 0x000000 }));
    this.marker.visible = false;
    this.scene.add(this.marker);
    this.raycaster = new THREE.Raycaster();
    this.raycaster.params.Points.threshold = this.size / 400;
    let down = null;
    const canvas = this.renderer.domElement;
    canvas.addEventListener('pointerdown', (e) => { down = [e.clientX, e.clientY]; });
    canvas.addEventListener('pointerup', (e) => {
      // a click, not the end of a drag
      if (down && Math.hypot(e.clientX - down[0], e.clientY - down[1]) < 4) this.pick(e.clientX, e.clientY);
      down = null;
    });
  }

  recolour() {
    const { header, arrays } = this;
    const n = header.points;
    const c = this.colours;
    if (this.mode === 'view') {
      const v = arrays['points.view'];
      for (let i = 0; i < n; i++) {
        const rgb = VIEW_COLOURS[v[i] % VIEW_COLOURS.length];
        c[3 * i] = rgb[0] / 255; c[3 * i + 1] = rgb[1] / 255; c[3 * i + 2] = rgb[2] / 255;
      }
    } else {
      const values = arrays[`points.${this.mode}`];
      const r = this.range;
      for (let i = 0; i < n; i++) {
        const rgb = diverging(header.colours, values[i] / r);
        c[3 * i] = rgb[0]; c[3 * i + 1] = rgb[1]; c[3 * i + 2] = rgb[2];
      }
    }
    this.points.geometry.attributes.color.needsUpdate = true;
    this.rangeInput.value = this.mode === 'view' ? '' : fmt(this.range);
    this.rangeInput.disabled = this.mode === 'view';
    this.drawColourBar();
    this.render();
  }

  drawColourBar() {
    const bar = this.colourBar;
    bar.textContent = '';
    if (this.mode === 'view') {
      this.header.views.forEach((name, i) => {
        const rgb = VIEW_COLOURS[i % VIEW_COLOURS.length];
        const sw = el('span', { class: 'view3d-swatch' });
        sw.style.background = `rgb(${rgb.join(',')})`;
        bar.append(sw, ` ${name} `);
      });
      return;
    }
    const canvas = el('canvas', { width: '256', height: '14', class: 'view3d-ramp' });
    const g = canvas.getContext('2d');
    for (let x = 0; x < 256; x++) {
      const rgb = diverging(this.header.colours, (x / 255) * 2 - 1);
      g.fillStyle = `rgb(${rgb.map((v) => Math.round(v * 255)).join(',')})`;
      g.fillRect(x, 0, 1, 14);
    }
    const r = this.range;
    bar.append(
      el('span', { class: 'view3d-min' }, `${fmt(-r)} mm`), ' ', canvas, ' ',
      el('span', { class: 'view3d-max' }, `+${fmt(r)} mm`),
      el('span', { class: 'view3d-what' }, this.mode === 'deviation' ? '  − inside · + outside the nominal' : '  residual against the fitted part'),
    );
  }

  pick(clientX, clientY) {
    const rect = this.renderer.domElement.getBoundingClientRect();
    const ndc = new THREE.Vector2(((clientX - rect.left) / rect.width) * 2 - 1, -((clientY - rect.top) / rect.height) * 2 + 1);
    this.raycaster.setFromCamera(ndc, this.camera);
    const hits = this.raycaster.intersectObject(this.points);
    if (!hits.length) {
      this.pickBox.textContent = 'no point there';
      this.marker.visible = false;
      this.render();
      return null;
    }
    // the nearest to the eye among those within the threshold of the ray
    const hit = hits[0];
    const i = hit.index;
    const p = this.arrays['points.position'];
    const d = this.arrays['points.deviation'][i];
    const res = this.arrays['points.residual'][i];
    const view = this.header.views[this.arrays['points.view'][i]] ?? String(this.arrays['points.view'][i]);
    const inlier = this.arrays['points.inlier'][i] === 1;
    this.marker.position.set(p[3 * i], p[3 * i + 1], p[3 * i + 2]);
    this.marker.visible = true;
    this.pickBox.textContent = '';
    this.pickBox.dataset.index = String(i);
    this.pickBox.dataset.x = String(p[3 * i]);
    this.pickBox.dataset.y = String(p[3 * i + 1]);
    this.pickBox.dataset.z = String(p[3 * i + 2]);
    this.pickBox.dataset.deviation = String(d);
    this.pickBox.append(
      `x ${fmt(p[3 * i], 3)}  y ${fmt(p[3 * i + 1], 3)}  z ${fmt(p[3 * i + 2], 3)} mm · `,
      el('b', { class: 'view3d-deviation' }, `deviation ${d >= 0 ? '+' : ''}${fmt(d)} mm`),
      ` · residual ${res >= 0 ? '+' : ''}${fmt(res)} mm · view ${view}${inlier ? '' : ' · outlier'}`,
    );
    this.render();
    return i;
  }

  look(dir) {
    const v = new THREE.Vector3(...dir).normalize();
    this.camera.position.copy(this.centre).addScaledVector(v, this.size * 1.2);
    // looking along Z, Y is up on the screen
    this.camera.up.set(0, 0, 1);
    if (Math.abs(v.z) > 0.99) this.camera.up.set(0, 1, 0);
    this.controls.target.copy(this.centre);
    this.camera.lookAt(this.centre);
    this.controls.update();
    this.render();
  }

  home() { this.look(VIEWS.iso); }

  render() {
    this.renderer.render(this.scene, this.camera);
    const rect = this.renderer.domElement;
    for (const { label, at } of this.regionLabels) {
      const s = at.clone().project(this.camera);
      label.style.display = this.regionGroup.visible && s.z < 1 ? '' : 'none';
      label.style.left = `${((s.x + 1) / 2) * rect.clientWidth}px`;
      label.style.top = `${((1 - s.y) / 2) * rect.clientHeight}px`;
    }
  }
}

function base64Bytes(text) {
  const bin = atob(text.replace(/\s+/g, ''));
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out.buffer;
}

async function start(root) {
  const t0 = performance.now();
  try {
    let buffer;
    if (root.dataset.sceneInline) {
      buffer = base64Bytes(document.getElementById(root.dataset.sceneInline).textContent);
    } else {
      const answer = await fetch(root.dataset.scene, { credentials: 'same-origin' });
      if (!answer.ok) throw new Error(`the scene: ${answer.status} ${(await answer.text()).trim()}`);
      buffer = await answer.arrayBuffer();
    }
    const view = new View(root, decode(buffer));
    (window.warpfitViews ||= []).push(view);
    root.dataset.points = String(view.header.points);
    root.dataset.loadMs = String(Math.round(performance.now() - t0));
    root.dataset.ready = '1';
  } catch (e) {
    root.textContent = `3D view unavailable: ${e.message}`;
    root.dataset.ready = 'error';
  }
}

function startAll() {
  document.querySelectorAll('.view3d').forEach((root) => start(root));
}

if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', startAll);
else startAll();
