// A 3D view of one mesh in the program's grid (three.js, vendored), drawn on demand.
//
// Meshes come from the server in grid coordinates: x, y, z = a0 (up), a1, a2 in voxel
// units, the grid spanning [0, 32]. The view maps them to three.js (y up) by a cyclic
// permutation, which keeps faces' winding (no mirror): three (x, y, z) = (a2, a0, a1),
// centred on the grid. The first camera looks from where img2prog's pictures look
// (render_voxels: azimuth 35, elevation 28), so the views match summary.png.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/OrbitControls.js';

export const GRID = 32;
const AZIMUTH = 35, ELEVATION = 28;  // degrees, as img2prog.vis.voxels.render_voxels
const BACKGROUND = 0xf6f6f4;

/** The 4x4 matrix from grid coordinates (a0, a1, a2) to the scene's (x, y, z). */
export function gridToScene() {
  const h = GRID / 2, m = new THREE.Matrix4();
  m.set(0, 0, 1, -h,
        1, 0, 0, -h,
        0, 1, 0, -h,
        0, 0, 0, 1);
  return m;
}

/** A colour per kind of part (statement IDs of img2prog.core.constants.DRAW_NAMES):
 *  the same part is the same colour in every view and session. */
export const PART_COLORS = {
  1: 0x8e6bbf, 17: 0x8e6bbf,              // Leg Cuboid, Leg Line
  2: 0xd98c3f, 3: 0xd98c3f, 4: 0xd98c3f,  // Top
  5: 0xc9a44c,                            // Layer
  6: 0x5b8fd1, 7: 0x5b8fd1,               // Support
  8: 0x4aa39a, 9: 0x4aa39a, 10: 0x4aa39a, // Base
  11: 0xb5655a, 12: 0x6bb3d6, 13: 0x9c9c4a, 14: 0xc77fb0,
  15: 0x5fae6b, 16: 0xd6c15a, 18: 0x7f9c5a,
};

export function partColor(id) {
  return new THREE.Color(PART_COLORS[id] ?? 0x999999);
}

/** A flat-shaded, non-indexed geometry of {vertices, faces[, face_ids]} (flat lists),
 *  each face coloured by its part, or by `color` when given. */
export function buildGeometry(data, color = null) {
  const v = data.vertices, f = data.faces, ids = data.face_ids, nf = f.length / 3;
  const pos = new Float32Array(nf * 9), col = new Float32Array(nf * 9);
  const cache = new Map();
  const colorOf = (id) => {
    if (color) return color;
    if (!cache.has(id)) cache.set(id, partColor(id));
    return cache.get(id);
  };
  for (let i = 0; i < nf; i++) {
    const c = colorOf(ids ? ids[i] : 0);
    for (let k = 0; k < 3; k++) {
      const vi = 3 * f[3 * i + k], o = 9 * i + 3 * k;
      pos[o] = v[vi]; pos[o + 1] = v[vi + 1]; pos[o + 2] = v[vi + 2];
      col[o] = c.r; col[o + 1] = c.g; col[o + 2] = c.b;
    }
  }
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
  g.setAttribute('color', new THREE.BufferAttribute(col, 3));
  g.computeVertexNormals();  // non-indexed: one normal per face, flat shading
  g.computeBoundingBox();
  return g;
}

/** [[lo a0, a1, a2], [hi ...]] of flat vertex coordinates, or null when there are none. */
export function bounds(vertices) {
  if (!vertices.length) return null;
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < vertices.length; i += 3) {
    for (let k = 0; k < 3; k++) {
      const x = vertices[i + k];
      if (x < lo[k]) lo[k] = x;
      if (x > hi[k]) hi[k] = x;
    }
  }
  return [lo, hi];
}

/** Drop a mesh and free its geometry; materials are the view's own and kept, since a
 *  material freed with its last mesh frees its shader program, compiled again for the next. */
function disposeObject(obj) {
  if (!obj) return;
  obj.traverse((o) => o.geometry?.dispose());
  obj.parent?.remove(obj);
}

export class View {
  /** A view in `el`; `onCamera(view)` hears each turn of its camera (to sync others). */
  constructor(el, { onCamera = null } = {}) {
    this.el = el;
    this.onCamera = onCamera;
    this.frames = 0;
    this.box = null;
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.camera = new THREE.PerspectiveCamera(30, 1, 0.5, 1000);
    this.camera.add(new THREE.DirectionalLight(0xffffff, 1.6).translateX(-0.6).translateY(1).translateZ(0.5));
    this.scene.add(this.camera, new THREE.HemisphereLight(0xffffff, 0x8a8070, 1.4));
    const floor = new THREE.GridHelper(GRID, GRID / 4, 0xbbbbbb, 0xdddddd);
    floor.position.y = -GRID / 2;
    this.scene.add(floor);
    this.grid = new THREE.Group();
    this.grid.matrixAutoUpdate = false;
    this.grid.matrix.copy(gridToScene());
    this.scene.add(this.grid);
    this.materials = {
      parts: new THREE.MeshStandardMaterial({ vertexColors: true, roughness: 0.8, metalness: 0.0, flatShading: true,
                                              polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1 }),
      edges: new THREE.LineBasicMaterial({ color: 0x333333, transparent: true, opacity: 0.35 }),
      overlay: new THREE.MeshStandardMaterial({ color: 0x3b6fd6, transparent: true, opacity: 0.3, depthWrite: false,
                                                flatShading: true }),
    };
    this.renderer = this.makeRenderer();
    this.webgl = this.renderer !== null;
    if (this.webgl) {
      el.appendChild(this.renderer.domElement);
      this.controls = new OrbitControls(this.camera, this.renderer.domElement);
      this.controls.addEventListener('change', () => { this.render(); this.onCamera?.(this); });
      new ResizeObserver(() => this.resize()).observe(el);
    } else {
      const note = document.createElement('div');
      note.className = 'no-webgl';
      note.textContent = 'WebGL is not available in this browser: the mesh is computed but not drawn.';
      el.appendChild(note);
    }
    this.lookFrom(new THREE.Vector3(0, 0, 0), GRID * 0.6);
  }

  /** A WebGL renderer, or null where the browser has no WebGL (the page still works). */
  makeRenderer() {
    try {
      const r = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
      r.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
      return r;
    } catch (e) {
      console.warn('img2prog: no WebGL:', e.message);
      return null;
    }
  }

  resize() {
    if (!this.webgl) return;
    const w = Math.max(this.el.clientWidth, 1), h = Math.max(this.el.clientHeight, 1);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  /** Put the camera on img2prog's picture direction, `radius` fitting the view. */
  lookFrom(target, radius) {
    const az = THREE.MathUtils.degToRad(AZIMUTH), el = THREE.MathUtils.degToRad(ELEVATION);
    // render_voxels' `toward` (a0, a1, a2) = (sin el, -cos el cos az, -cos el sin az), in scene axes
    const toward = new THREE.Vector3(-Math.cos(el) * Math.sin(az), Math.sin(el), -Math.cos(el) * Math.cos(az));
    const dist = radius / Math.sin(THREE.MathUtils.degToRad(this.camera.fov / 2));
    this.camera.position.copy(target).addScaledVector(toward, dist);
    this.camera.lookAt(target);
    if (this.controls) { this.controls.target.copy(target); this.controls.update(); }
  }

  /** Frame the current mesh (or the grid when there is none). */
  fit() {
    if (!this.box || this.box.isEmpty()) return this.lookFrom(new THREE.Vector3(), GRID * 0.6);
    const sphere = this.box.clone().applyMatrix4(gridToScene()).getBoundingSphere(new THREE.Sphere());
    this.lookFrom(sphere.center, Math.max(sphere.radius, 4) * 1.08);
  }

  /** Show `data` ({vertices, faces[, face_ids]}); `fit` frames it. */
  setMesh(data, { fit = false, color = null } = {}) {
    disposeObject(this.mesh);
    const geometry = buildGeometry(data, color ? new THREE.Color(color) : null);
    this.mesh = new THREE.Mesh(geometry, this.materials.parts);
    if (!color) {  // part edges: boxes read better with their outlines
      this.mesh.add(new THREE.LineSegments(new THREE.EdgesGeometry(geometry, 25), this.materials.edges));
    }
    this.grid.add(this.mesh);
    this.box = geometry.boundingBox;
    if (fit) this.fit();
    this.render();
  }

  /** A see-through second mesh over the first (the executor's voxels), or none. */
  setOverlay(data) {
    disposeObject(this.overlay);
    this.overlay = null;
    if (data) {
      this.overlay = new THREE.Mesh(buildGeometry(data, new THREE.Color(0x3b6fd6)), this.materials.overlay);
      this.grid.add(this.overlay);
    }
    this.render();
  }

  /** Take another view's camera (views of one session turn together). */
  copyCamera(other) {
    if (!this.webgl || !other.controls) return;
    this.camera.position.copy(other.camera.position);
    this.camera.quaternion.copy(other.camera.quaternion);
    this.controls.target.copy(other.controls.target);
    this.render();
  }

  setStale(stale) { this.el.classList.toggle('stale', stale); }

  render() {
    if (!this.webgl) return;
    this.renderer.render(this.scene, this.camera);
    this.frames += 1;
  }
}
