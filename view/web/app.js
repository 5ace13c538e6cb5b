// pmp view: the page. Plain JavaScript over the server's JSON and binary endpoints
// (view/README.md); three.js (embedded by the server) draws the 3D view.
'use strict';

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const TOKEN = params.get('token') || '';
const PAGE = 100;  // episodes per page of the list

// Everything the page currently shows, mirrored into #pmp-status for scripts and tests.
const status = {
  ready: false, source: null, kind: null, episodes_total: null, episodes_listed: 0,
  episode: null, step: null, cameras: [], images: {}, points: 0, point_kind: null,
  webgl: null, plots: {}, panels: {}, errors: [], run: null, eval: null,
};
let pending = 0;
function publish() {
  status.ready = pending === 0;
  for (const id of ['episode-panel', 'timeline-panel', 'cameras-panel', 'scene-panel',
                    'plots-panel', 'facts-panel', 'run-view', 'eval-view']) {
    const el = $(id);
    if (!el || el.offsetParent === null) { delete status.panels[id]; continue; }
    const r = el.getBoundingClientRect();
    status.panels[id] = { x: Math.round(r.left + scrollX), y: Math.round(r.top + scrollY),
                          w: Math.round(r.width), h: Math.round(r.height) };
  }
  $('pmp-status').textContent = JSON.stringify(status);
  $('busy').textContent = pending ? 'loading…' : '';
}

function showError(message) {
  status.errors.push(message);
  const bar = $('error-bar');
  bar.hidden = false;
  bar.textContent = status.errors.slice(-3).join('\n');
  publish();
}

function apiUrl(path, query) {
  const q = new URLSearchParams(query || {});
  if (TOKEN) q.set('token', TOKEN);
  const s = q.toString();
  return '/api/' + path + (s ? '?' + s : '');
}

// Fetches an API path; failures are shown with the server's message and rethrown. A request
// superseded by a newer one (fast scrubbing) is aborted through `signal` and stays quiet.
async function api(path, query, kind, signal) {
  pending++; publish();
  try {
    const res = await fetch(apiUrl(path, query), { signal });
    if (!res.ok) {
      let msg = res.status + ' ' + res.statusText;
      try { msg = (await res.json()).error || msg; } catch (e) { /* not JSON */ }
      throw new Error(path + ': ' + msg);
    }
    if (kind === 'binary') return { headers: res.headers, body: await res.arrayBuffer() };
    if (kind === 'blob') return { headers: res.headers, body: await res.blob() };
    return await res.json();
  } catch (e) {
    if (e.name !== 'AbortError') showError(e.message);
    throw e;
  } finally {
    pending--; publish();
  }
}

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === 'class') e.className = v; else if (k === 'text') e.textContent = v;
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}
const fmt = (v, d = 3) => (v === null || v === undefined || Number.isNaN(v)) ? '–'
  : (Math.abs(v) >= 1e4 || (Math.abs(v) < 1e-3 && v !== 0) ? v.toExponential(2) : (+v).toFixed(d));
function bytes(n) {
  const u = ['B', 'KiB', 'MiB', 'GiB', 'TiB']; let i = 0;
  while (n >= 1024 && i < u.length - 1) { n /= 1024; i++; }
  return n.toFixed(i ? 1 : 0) + ' ' + u[i];
}
const PALETTE = ['#5aa9ff', '#ff8c42', '#5ccf7d', '#e05cd0', '#f2d45c', '#7fdbda', '#ff6b6b',
                 '#b39ddb', '#a5d66f', '#ffab91', '#90a4ae', '#4dd0e1'];

// ---------------------------------------------------------------- sources
let sources = [];
async function loadSources() {
  const data = await api('sources');
  sources = data.sources;
  const sel = $('source-select');
  sel.innerHTML = '';
  for (const s of sources) sel.append(el('option', { value: s.id, text: s.kind + ': ' + s.name }));
  $('source-path').textContent = data.root;
  const hash = new URLSearchParams(location.hash.slice(1));
  const want = hash.has('source') ? +hash.get('source') : (sources.find((s) => s.kind === 'dataset') || sources[0]).id;
  sel.value = want;
  sel.onchange = () => openSource(+sel.value);
  await openSource(want, hash);
}

async function openSource(id, hash) {
  const s = sources.find((x) => x.id === id);
  if (!s) { showError('no source ' + id); return; }
  status.source = id; status.kind = s.kind;
  for (const v of ['dataset-view', 'run-view', 'eval-view']) $(v).hidden = true;
  if (s.kind === 'dataset') await openDataset(s, hash);
  if (s.kind === 'run') await openRun(s);
  if (s.kind === 'eval') await openEval(s);
  publish();
}

// ---------------------------------------------------------------- dataset
const ds = { id: null, info: null, offset: 0, total: 0, episode: null, step: 0, series: null,
             playing: null, aborter: null };

async function openDataset(s, hash) {
  ds.id = s.id; ds.offset = 0; ds.episode = null; ds.info = null; ds.series = null;
  $('f-task').length = 1;  // "every task"; this dataset's tasks come with its info
  $('plots').dataset.episode = '';
  $('dataset-view').hidden = false;
  $('colormap').src = apiUrl('colormap.png');
  // The list first: it needs no summary, so a dataset of any size shows at once.
  const list = loadEpisodes();
  api('ds/' + s.id + '/info').then(renderInfo).catch(() => {});
  await list;
  let episode = hash && hash.has('episode') ? +hash.get('episode') : null;
  if (episode === null && status.episodes_listed > 0) episode = +$('episode-list').firstChild.dataset.index;
  if (episode !== null) await openEpisode(episode, hash && hash.has('step') ? +hash.get('step') : 0);
}

function filterQuery() {
  const q = { offset: ds.offset, limit: PAGE };
  if ($('f-task').value) q.task = $('f-task').value;
  if ($('f-text').value.trim()) q.q = $('f-text').value.trim();
  if ($('f-min').value) q.min_len = $('f-min').value;
  if ($('f-max').value) q.max_len = $('f-max').value;
  if ($('f-success').value) q.success = $('f-success').value;
  return q;
}

async function loadEpisodes() {
  const page = await api('ds/' + ds.id + '/episodes', filterQuery());
  ds.total = page.total;
  const list = $('episode-list');
  list.innerHTML = '';
  for (const e of page.episodes) {
    const mark = e.success === null ? '' : (e.success ? '✓' : '✗');
    const li = el('li', { 'data-index': e.index, title: e.instruction || e.key },
      el('span', { class: 'key', text: e.index + '  ' + e.key }),
      el('span', { class: e.success ? 'ok' : 'fail', text: mark }),
      el('span', { class: 'muted', text: e.num_steps }));
    li.onclick = () => openEpisode(e.index, 0);
    if (ds.episode && ds.episode.index === e.index) li.classList.add('current');
    list.append(li);
  }
  status.episodes_total = page.total;
  status.episodes_listed = page.episodes.length;
  const first = page.total ? page.offset + 1 : 0;
  $('episode-count').textContent = page.total + ' of ' + page.episodes_in_dataset + ' episodes';
  $('page-label').textContent = first + '–' + (page.offset + page.episodes.length);
  $('page-prev').disabled = page.offset === 0;
  $('page-next').disabled = page.offset + page.episodes.length >= page.total;
  publish();
}

function renderInfo(info) {
  ds.info = info;
  const tasks = Object.keys((info.language || {}).tasks || {}).filter((t) => t);
  const sel = $('f-task');
  for (const t of tasks) sel.append(el('option', { value: t, text: t }));
  const facts = $('facts');
  facts.innerHTML = '';
  facts.append(el('div', { class: 'muted', text:
    `version ${info.version} (${info.versions.length} openable: ${info.versions[0]}–${info.versions[info.versions.length - 1]}) · format ${info.format_version} · ` +
    `${info.episodes} episodes · ${info.total_steps} steps · ${bytes(info.on_disk_bytes)} on disk` +
    (info.rate_hz ? ` · ${info.rate_hz} Hz` : '') + ` · written by ${info.writer} at ${info.created_utc}` }));
  const t = el('table');
  t.append(el('tr', {}, ...['stream', 'dtype', 'shape', 'codec', 'filter', 'stored', 'raw', 'ratio']
    .map((h) => el('th', { text: h }))));
  for (const s of info.streams) {
    t.append(el('tr', {}, el('td', { class: 'mono', text: s.name }), el('td', { text: s.dtype }),
      el('td', { text: '[' + s.shape.join(', ') + ']' }), el('td', { text: s.codec }),
      el('td', { text: s.filter }), el('td', { class: 'num', text: bytes(s.stored_bytes) }),
      el('td', { class: 'num', text: bytes(s.raw_bytes) }),
      el('td', { class: 'num', text: s.ratio ? s.ratio.toFixed(2) + '×' : '–' })));
  }
  facts.append(t);
  // statistics: {stream: [per-channel summaries]} (pmp inspect --json)
  const statistics = Object.entries(info.statistics || {});
  if (statistics.length) {
    const d = el('details', {}, el('summary', { text: 'Statistics per channel' }));
    const st = el('table');
    st.append(el('tr', {}, ...['stream', 'ch', 'mean', 'std', 'min', 'p01', 'p50', 'p99', 'max']
      .map((h) => el('th', { text: h }))));
    for (const [stream, channels] of statistics) {
      for (const c of channels.slice(0, 16)) {
        st.append(el('tr', {}, el('td', { class: 'mono', text: stream }), el('td', { text: c.channel }),
          ...['mean', 'std', 'min', 'p01', 'p50', 'p99', 'max'].map((k) => el('td', { class: 'num', text: fmt(c[k]) }))));
      }
    }
    d.append(st);
    facts.append(d);
  }
  const attrs = info.attrs || {};
  if (attrs.normalizers) {
    const d = el('details', {}, el('summary', { text: 'Normalisers (pmp preprocess stats)' }));
    d.append(el('pre', { text: JSON.stringify(attrs.normalizers, null, 1).slice(0, 20000) }));
    facts.append(d);
  }
  const d = el('details', {}, el('summary', { text: 'Dataset attributes' }));
  d.append(el('pre', { text: JSON.stringify(attrs, null, 1).slice(0, 40000) }));
  facts.append(d);
  drawPlots();
  publish();
}

async function openEpisode(index, step) {
  stopPlaying();
  const e = await api('ds/' + ds.id + '/episode/' + index);
  ds.episode = e;
  status.episode = index;
  status.cameras = e.cameras.map((c) => c.name);
  for (const li of $('episode-list').children) li.classList.toggle('current', +li.dataset.index === index);
  $('episode-title').textContent = `Episode ${e.index}: ${e.key}`;
  const bits = [`${e.num_steps} steps`];
  if (e.task) bits.push('task ' + e.task);
  if (e.success !== null) bits.push(e.success ? 'success' : 'failure');
  if (e.rate_hz) bits.push(e.rate_hz + ' Hz');
  $('episode-meta').textContent = bits.join(' · ');
  $('scrubber').max = Math.max(0, e.num_steps - 1);
  const kinds = $('cloud-kind');
  kinds.innerHTML = '';
  kinds.append(el('option', { value: 'pointmap', text: 'point maps (fused)' }));
  if (e.clouds.pointcloud) kinds.append(el('option', { value: 'pointcloud', text: 'pointcloud (FPS)' }));
  if (e.clouds.patches) kinds.append(el('option', { value: 'patches', text: 'patches (FPS + KNN)' }));
  buildCameraTiles(e);
  scene.resetView = true;
  ds.series = null;
  const series = api('ds/' + ds.id + '/episode/' + index + '/series').then((s) => { ds.series = s; drawPlots(); })
    .catch(() => {});
  location.hash = `source=${ds.id}&episode=${index}&step=${step}`;
  await Promise.all([series, setStep(Math.min(step, Math.max(0, e.num_steps - 1)))]);
}

function buildCameraTiles(e) {
  const root = $('cameras');
  root.innerHTML = '';
  for (const c of e.cameras) {
    const row = el('div', { class: 'camera', 'data-camera': c.name }, el('div', { class: 'name', text: c.name }));
    const kinds = [['rgb', c.rgb], ['depth', c.depth], ['pointmap', c.pointmap || c.pointmap_computed],
                   ['valid', c.pointmap || c.pointmap_computed]];
    for (const [kind, has] of kinds) {
      const tile = el('div', { class: 'tile' });
      if (!has) tile.append(el('div', { class: 'missing', text: 'no ' + kind }));
      else tile.append(el('figure', {}, el('img', { 'data-kind': kind, alt: c.name + ' ' + kind }),
        el('figcaption', { text: kind })));
      row.append(tile);
    }
    root.append(row);
  }
}

async function setStep(step) {
  const e = ds.episode;
  if (!e) return;
  step = Math.max(0, Math.min(step, e.num_steps - 1));
  ds.step = step;
  status.step = step;
  $('scrubber').value = step;
  $('step-label').textContent = `step ${step} / ${e.num_steps - 1}` + (e.rate_hz ? ` · ${(step / e.rate_hz).toFixed(2)} s` : '');
  const seg = e.language.filter((s) => s.start <= step && step < s.end);
  $('instruction').textContent = seg.length ? seg.map((s) => '“' + s.text + '”' + (s.task ? ' (' + s.task + ')' : '')).join('  ') : '';
  drawTimeline();
  drawPlots();
  history.replaceState(null, '', `#source=${ds.id}&episode=${e.index}&step=${step}`);
  // Newer steps supersede older requests still in flight.
  if (ds.aborter) ds.aborter.abort();
  const aborter = new AbortController();
  ds.aborter = aborter;
  const jobs = [];
  for (const row of $('cameras').children) {
    const camera = row.dataset.camera;
    for (const img of row.querySelectorAll('img')) jobs.push(loadImage(img, camera, img.dataset.kind, step, aborter.signal));
  }
  jobs.push(loadScene(step, aborter.signal));
  await Promise.allSettled(jobs);
  publish();
}

async function loadImage(img, camera, kind, step, signal) {
  let r;
  try {
    r = await api('ds/' + ds.id + '/episode/' + ds.episode.index + '/image', { camera, kind, step }, 'blob', signal);
  } catch (e) { return; }
  const url = URL.createObjectURL(r.body);
  await new Promise((resolve) => { img.onload = resolve; img.onerror = resolve; img.src = url; });
  const old = img.dataset.url; img.dataset.url = url; if (old) URL.revokeObjectURL(old);
  const cap = img.parentElement.querySelector('figcaption');
  const h = (k) => r.headers.get(k);
  let text = `${kind} ${img.naturalWidth}×${img.naturalHeight}`;
  if (kind === 'depth') text = h('X-Pmp-Min') ? `depth ${fmt(+h('X-Pmp-Min'))}–${fmt(+h('X-Pmp-Max'))} m` : 'depth: none valid';
  if (kind === 'pointmap') {
    const rg = (h('X-Pmp-Range') || '').split(',').map(Number);
    text = rg.length === 6 ? `xyz x ${fmt(rg[0], 2)}…${fmt(rg[1], 2)} y ${fmt(rg[2], 2)}…${fmt(rg[3], 2)} z ${fmt(rg[4], 2)}…${fmt(rg[5], 2)}` : 'xyz: none valid';
    if (h('X-Pmp-Computed') === '1') text += ' (from depth)';
  }
  if (kind === 'valid') text = `valid ${h('X-Pmp-Valid')} px`;
  cap.textContent = text;
  // What the browser decoded: the centre pixel and the top-left one, for the page's status.
  const c = document.createElement('canvas');
  c.width = img.naturalWidth; c.height = img.naturalHeight;
  const g = c.getContext('2d');
  g.drawImage(img, 0, 0);
  const px = (x, y) => Array.from(g.getImageData(x, y, 1, 1).data);
  status.images[camera + '/' + kind] = { width: c.width, height: c.height, step,
    top_left: px(0, 0), centre: px(c.width >> 1, c.height >> 1) };
}

function drawTimeline() {
  const e = ds.episode;
  const cv = $('timeline');
  const w = cv.clientWidth || 800;
  // Overlapping segments (CALVIN's annotations overlap) go on separate lanes.
  const lanes = [];
  const lane = e.language.map((s) => {
    let k = lanes.findIndex((end) => end <= s.start);
    if (k < 0) { k = lanes.length; lanes.push(0); }
    lanes[k] = s.end;
    return k;
  });
  cv.width = w;
  cv.height = 20 + 14 * Math.max(1, lanes.length);
  const g = cv.getContext('2d');
  g.clearRect(0, 0, w, cv.height);
  g.fillStyle = '#2a2e36';
  g.fillRect(0, 4, w, 10);
  const x = (s) => e.num_steps <= 1 ? 0 : (s / (e.num_steps - 1)) * (w - 2) + 1;
  const tasks = [...new Set(e.language.map((s) => s.task || s.text))];
  e.language.forEach((s, i) => {
    const y = 18 + 14 * lane[i];
    const x0 = x(s.start), width = Math.max(2, x(Math.max(s.start, s.end - 1)) - x0 + 2);
    g.fillStyle = PALETTE[tasks.indexOf(s.task || s.text) % PALETTE.length];
    g.fillRect(x0, y, width, 12);
    g.save();
    g.beginPath(); g.rect(x0, y, width, 12); g.clip();
    g.fillStyle = '#101216';
    g.font = '11px sans-serif';
    g.fillText((s.task || s.text).slice(0, 60), x0 + 3, y + 10);
    g.restore();
  });
  g.fillStyle = '#5aa9ff';
  g.fillRect(0, 4, x(ds.step), 10);
  g.fillStyle = '#fff';
  g.fillRect(x(ds.step) - 1, 0, 3, cv.height);
}

function stopPlaying() {
  if (ds.playing) { clearTimeout(ds.playing); ds.playing = null; }
  $('play').innerHTML = '&#9654;';
}
function togglePlay() {
  if (ds.playing) { stopPlaying(); return; }
  if (!ds.episode) return;
  $('play').innerHTML = '&#10073;&#10073;';
  const period = 1000 / (ds.episode.rate_hz || 10);
  const tick = async () => {
    const t0 = performance.now();
    if (ds.step >= ds.episode.num_steps - 1) { stopPlaying(); return; }
    await setStep(ds.step + 1);
    if (ds.playing) ds.playing = setTimeout(tick, Math.max(0, period - (performance.now() - t0)));
  };
  ds.playing = setTimeout(tick, 0);
}

// ---------------------------------------------------------------- plots
function drawPlots() {
  const root = $('plots');
  const s = ds.series;
  if (!s || !ds.episode || s.episode !== ds.episode.index) { return; }
  const names = Object.keys(s.streams);
  if (root.dataset.episode !== ds.id + ':' + s.episode) {
    root.innerHTML = '';
    root.dataset.episode = ds.id + ':' + s.episode;
    for (const name of names) {
      root.append(el('div', { class: 'plot', 'data-stream': name },
        el('h3', { class: 'mono', text: name }), el('canvas', { height: 190 }),
        el('div', { class: 'legend-row' }), el('div', { class: 'muted norm' })));
    }
    root.dataset.legends = '';
    status.plots = {};
    for (const name of names) status.plots[name] = { channels: s.streams[name].names, steps: s.num_steps };
  }
  if (!names.length) root.textContent = 'No low-dimensional streams.';
  // Legends name each channel with its range over the dataset (stored statistics: p01..p99)
  // and the normaliser the trainer uses, once the dataset's facts have arrived.
  const haveInfo = ds.info ? 'info' : 'none';
  if (root.dataset.legends !== haveInfo) {
    root.dataset.legends = haveInfo;
    for (const div of root.children) {
      const name = div.dataset.stream;
      const stats = ds.info && (ds.info.statistics || {})[name];
      const legend = div.querySelector('.legend-row');
      legend.innerHTML = '';
      s.streams[name].names.forEach((n, i) => {
        const c = stats && stats.find((ch) => ch.channel === i);
        legend.append(el('span', { title: c ? `mean ${fmt(c.mean)} std ${fmt(c.std)} min ${fmt(c.min)} max ${fmt(c.max)}` : '' },
          el('span', { class: 'swatch', style: 'background:' + PALETTE[i % PALETTE.length] }),
          n + (c ? ` [${fmt(c.p01, 2)}, ${fmt(c.p99, 2)}]` : '')));
      });
      const norm = ds.info && ds.info.attrs && ds.info.attrs.normalizers && ds.info.attrs.normalizers[name];
      div.querySelector('.norm').textContent = norm ? 'normaliser (pmp preprocess stats): ' + Object.keys(norm).filter((k) => k !== 'stats').join(', ') +
        (norm.minmax && norm.minmax.range ? ` → range [${norm.minmax.range.join(', ')}]` : '') : '';
    }
  }
  for (const div of root.children) {
    const data = s.streams[div.dataset.stream];
    if (data) plotSeries(div.querySelector('canvas'), data.values, ds.step);
  }
}

// Lines over the steps (or over `xs`); nulls break a line unless `bridge` (sparse curves such
// as validation losses, logged every few hundred steps, are joined and dotted instead).
function plotSeries(cv, columns, mark, xs, bridge) {
  const w = cv.clientWidth || 800, h = cv.height;
  cv.width = w;
  const g = cv.getContext('2d');
  g.clearRect(0, 0, w, h);
  let lo = Infinity, hi = -Infinity, n = 0;
  for (const col of columns) { n = Math.max(n, col.length); for (const v of col) if (v !== null) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }
  if (!(hi > lo)) { hi = lo + 1; lo -= 1; }
  const left = 48, pad = 8;
  const x0 = xs ? xs[0] : 0, x1 = xs ? xs[xs.length - 1] : n - 1;
  const X = (i) => left + (x1 <= x0 ? 0 : (((xs ? xs[i] : i) - x0) / (x1 - x0)) * (w - left - pad));
  const Y = (v) => pad + (1 - (v - lo) / (hi - lo)) * (h - 2 * pad);
  g.strokeStyle = '#343943'; g.fillStyle = '#9097a3'; g.font = '11px sans-serif';
  for (let k = 0; k <= 4; k++) {
    const v = lo + (k / 4) * (hi - lo);
    g.beginPath(); g.moveTo(left, Y(v)); g.lineTo(w - pad, Y(v)); g.stroke();
    g.fillText(fmt(v, 2), 2, Y(v) + 4);
  }
  columns.forEach((col, c) => {
    g.strokeStyle = PALETTE[c % PALETTE.length]; g.lineWidth = 1.4; g.beginPath();
    let started = false;
    let values = 0;
    col.forEach((v, i) => { if (v === null) { if (!bridge) started = false; return; } values++; if (!started) { g.moveTo(X(i), Y(v)); started = true; } else g.lineTo(X(i), Y(v)); });
    g.stroke();
    if (bridge && values < 200) {
      g.fillStyle = PALETTE[c % PALETTE.length];
      col.forEach((v, i) => { if (v !== null) g.fillRect(X(i) - 2, Y(v) - 2, 4, 4); });
    }
  });
  if (mark !== null && mark !== undefined) {
    g.strokeStyle = '#ffffff'; g.lineWidth = 1; g.beginPath(); g.moveTo(X(mark), 0); g.lineTo(X(mark), h); g.stroke();
  }
}

// ---------------------------------------------------------------- 3D
const scene = { ready: false, resetView: true };
function initScene() {
  const host = $('scene');
  try {
    const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    renderer.setPixelRatio(window.devicePixelRatio || 1);
    renderer.setSize(host.clientWidth || 800, host.clientHeight || 460);
    host.append(renderer.domElement);
    const three = new THREE.Scene();
    three.background = new THREE.Color(0x0c0d10);
    const camera = new THREE.PerspectiveCamera(50, (host.clientWidth || 800) / (host.clientHeight || 460), 0.01, 200);
    camera.up.set(0, 0, 1);  // pmp's world frame: z up
    camera.position.set(1.5, -1.5, 1.2);
    const controls = new THREE.OrbitControls(camera, renderer.domElement);
    three.add(new THREE.AxesHelper(0.2));
    const grid = new THREE.GridHelper(2, 20, 0x444444, 0x2a2a2a);
    grid.rotation.x = Math.PI / 2;
    three.add(grid);
    Object.assign(scene, { renderer, three, camera, controls, ready: true, points: null, frusta: null, ee: null, trail: null });
    controls.addEventListener('change', () => renderer.render(three, camera));
    window.addEventListener('resize', () => {
      renderer.setSize(host.clientWidth, host.clientHeight);
      camera.aspect = host.clientWidth / host.clientHeight; camera.updateProjectionMatrix();
      renderer.render(three, camera);
    });
    status.webgl = true;
  } catch (e) {
    status.webgl = false;
    host.append(el('div', { class: 'missing', text: '3D view needs WebGL: ' + e.message }));
  }
}

function disposeObject(o) {
  if (!o) return;
  scene.three.remove(o);
  o.traverse((c) => { if (c.geometry) c.geometry.dispose(); if (c.material) c.material.dispose(); });
}

async function loadScene(step, signal) {
  if (!scene.ready) return;
  const e = ds.episode;
  const kind = $('cloud-kind').value || 'pointmap';
  const base = 'ds/' + ds.id + '/episode/' + e.index;
  let cloud, info;
  try {
    [cloud, info] = await Promise.all([
      api(base + '/cloud', { step, kind }, 'binary', signal),
      api(base + '/step', { step }, 'json', signal)]);
  } catch (err) { return; }
  const n = +cloud.headers.get('X-Pmp-Points');
  const xyz = new Float32Array(cloud.body, 0, n * 3);
  const rgb = new Uint8Array(cloud.body, n * 12, n * 3);
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(xyz, 3));
  geometry.setAttribute('color', new THREE.BufferAttribute(rgb, 3, true));
  const material = new THREE.PointsMaterial({ size: +$('point-size').value / 300, vertexColors: true });
  disposeObject(scene.points);
  scene.points = new THREE.Points(geometry, material);
  scene.three.add(scene.points);
  status.points = geometry.attributes.position.count;
  status.point_kind = kind;
  $('scene-info').textContent = `${n} points` + (cloud.headers.get('X-Pmp-Cameras') ? ' (' + cloud.headers.get('X-Pmp-Cameras') + ')' : '') +
    (cloud.headers.get('X-Pmp-Stride') > 1 ? ', every ' + cloud.headers.get('X-Pmp-Stride') + 'th pixel' : '');
  drawFrusta(info);
  drawEndEffector(info);
  drawPlan(info);
  if (scene.resetView && n > 0) {
    // Framed on the bulk of the points (median centre, 80th percentile distance): far
    // background such as walls or the floor would otherwise shrink the scene to a dot.
    const median = (k) => { const v = []; for (let i = k; i < xyz.length; i += 3) v.push(xyz[i]); v.sort((a, b) => a - b); return v[v.length >> 1]; };
    const c = new THREE.Vector3(median(0), median(1), median(2));
    const d = [];
    for (let i = 0; i < xyz.length; i += 3) d.push(Math.hypot(xyz[i] - c.x, xyz[i + 1] - c.y, xyz[i + 2] - c.z));
    d.sort((a, b) => a - b);
    const r = Math.max(0.05, d[Math.floor(0.8 * (d.length - 1))]);
    scene.controls.target.copy(c);
    scene.camera.position.set(c.x + 1.3 * r, c.y - 1.3 * r, c.z + 1.0 * r);
    scene.controls.update();
    scene.resetView = false;
  }
  scene.renderer.render(scene.three, scene.camera);
}

// Each camera with extrinsics as a wire pyramid: apex at the camera, base at 0.1 m depth
// through the image corners (OpenCV axes: x right, y down, z forward).
function drawFrusta(info) {
  disposeObject(scene.frusta);
  scene.frusta = new THREE.Group();
  if ($('show-frusta').checked) {
    let i = 0;
    for (const [name, c] of Object.entries(info.cameras)) {
      const m = c.extrinsics, k = c.intrinsics;
      if (!m) continue;
      const depth = 0.1;
      const w = k ? k.width : 1, h = k ? k.height : 1;
      const corner = (u, v) => k ? [(u - k.cx) / k.fx * depth, (v - k.cy) / k.fy * depth, depth] : [(u - 0.5) * depth, (v - 0.5) * depth, depth];
      const local = [[0, 0, 0], corner(0, 0), corner(w, 0), corner(w, h), corner(0, h)];
      const flip = k && k.convention === 'opengl';
      const world = local.map(([x, y, z]) => {
        if (flip) { y = -y; z = -z; }
        return new THREE.Vector3(m[0] * x + m[1] * y + m[2] * z + m[3], m[4] * x + m[5] * y + m[6] * z + m[7], m[8] * x + m[9] * y + m[10] * z + m[11]);
      });
      const pts = [];
      for (let j = 1; j <= 4; j++) pts.push(world[0], world[j], world[j], world[j % 4 + 1]);
      const g = new THREE.BufferGeometry().setFromPoints(pts);
      scene.frusta.add(new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: PALETTE[i++ % PALETTE.length] })));
    }
  }
  scene.three.add(scene.frusta);
}

function drawEndEffector(info) {
  disposeObject(scene.ee);
  disposeObject(scene.trail);
  scene.ee = null; scene.trail = null;
  if (!$('show-ee').checked || !info.ee) return;
  const p = info.ee.position;
  scene.ee = new THREE.Mesh(new THREE.SphereGeometry(0.012, 16, 12), new THREE.MeshBasicMaterial({ color: 0xffd54f }));
  scene.ee.position.set(p[0], p[1], p[2]);
  // The end effector's axes (x red, y green, z blue, 5 cm) where its orientation is known.
  const R = info.ee.rotation;
  if (R) {
    [0xff5555, 0x55ff55, 0x5599ff].forEach((color, k) => {
      const tip = new THREE.Vector3(0.05 * R[k], 0.05 * R[3 + k], 0.05 * R[6 + k]);
      const g = new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(0, 0, 0), tip]);
      scene.ee.add(new THREE.Line(g, new THREE.LineBasicMaterial({ color })));
    });
  }
  scene.three.add(scene.ee);
  // The whole episode's end-effector path, when the series holds the stream.
  const series = ds.series && ds.series.streams[info.ee.stream];
  if (series && series.values.length >= 3) {
    const pts = series.values[0].map((x, i) => new THREE.Vector3(x, series.values[1][i], series.values[2][i]));
    scene.trail = new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts), new THREE.LineBasicMaterial({ color: 0xffd54f }));
    scene.three.add(scene.trail);
  }
}

// A recorded rollout's plan in force (pmp eval recordings): the predicted chunk's TCP path.
function drawPlan(info) {
  disposeObject(scene.plan);
  scene.plan = null;
  status.plan_points = info.plan ? info.plan.points.length : 0;
  if (!info.plan || !info.plan.points.length) return;
  scene.plan = new THREE.Group();
  const pts = info.plan.points.map((p) => new THREE.Vector3(p[0], p[1], p[2]));
  scene.plan.add(new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts), new THREE.LineBasicMaterial({ color: 0xff4fd8 })));
  for (const p of pts) {
    const dot = new THREE.Mesh(new THREE.SphereGeometry(0.006, 8, 6), new THREE.MeshBasicMaterial({ color: 0xff4fd8 }));
    dot.position.copy(p);
    scene.plan.add(dot);
  }
  scene.three.add(scene.plan);
  $('scene-info').textContent += ` · predicted chunk: ${pts.length} points` + (info.plan.planned_here ? ' (planned at this step)' : '');
}

// ---------------------------------------------------------------- runs and evaluations
async function openRun(s) {
  $('run-view').hidden = false;
  const run = await api('run/' + s.id);
  $('run-title').textContent = 'Training run ' + s.name;
  const cols = Object.keys(run.metrics.columns).filter((c) => c !== 'step');
  const steps = run.metrics.columns.step;
  const picks = $('run-columns');
  picks.innerHTML = '';
  const preferred = ['loss', 'val_loss', 'val_action_mse', 'lr', 'grad_norm'];
  for (const c of cols) {
    const box = el('input', { type: 'checkbox', value: c });
    box.checked = preferred.slice(0, 3).includes(c);
    picks.append(el('label', {}, box, ' ' + c));
  }
  if (!picks.querySelector('input:checked') && cols.length) picks.querySelector('input').checked = true;
  // One chart per curve, against the optimiser step: losses and learning rates differ by
  // orders of magnitude, so they do not share an axis.
  const draw = () => {
    const chosen = Array.from(picks.querySelectorAll('input:checked')).map((b) => b.value);
    const root = $('run-plots');
    root.innerHTML = '';
    for (const c of chosen) {
      const cv = el('canvas', { height: 200 });
      const last = run.metrics.columns[c].filter((v) => v !== null).pop();
      root.append(el('div', { class: 'plot' }, el('h3', { class: 'mono', text: `${c}  (last ${fmt(last, 4)})` }), cv));
      plotSeries(cv, [run.metrics.columns[c]], null, steps, true);
    }
    status.run = { rows: run.metrics.rows, columns: cols, shown: chosen, checkpoints: run.checkpoints.length };
    publish();
  };
  picks.onchange = draw;
  draw();
  $('run-meta').textContent = `${run.metrics.rows} logged steps` + (run.metrics.stride > 1 ? ` (every ${run.metrics.stride}th shown)` : '') +
    (run.metrics.bad_lines ? ` · ${run.metrics.bad_lines} unfinished line(s) skipped` : '');
  const t = $('run-checkpoints');
  t.innerHTML = '';
  t.append(el('tr', {}, el('th', { text: 'file' }), el('th', { text: 'step' }), el('th', { text: 'size' })));
  for (const c of run.checkpoints) t.append(el('tr', {}, el('td', { class: 'mono', text: c.file }), el('td', { class: 'num', text: c.step }), el('td', { class: 'num', text: bytes(c.bytes) })));
  $('run-config').textContent = JSON.stringify(run.config, null, 2);
}

async function openEval(s) {
  $('eval-view').hidden = false;
  const r = await api('eval/' + s.id);
  $('eval-title').textContent = 'Evaluation ' + s.name + (r.variant ? ' — ' + r.variant : '');
  const a = r.average || {};
  $('eval-summary').textContent = `success ${fmt(100 * a.success_rate, 1)} % (${a.successes}/${a.episodes}, 95 % CI ${fmt(100 * a.ci_low, 1)}–${fmt(100 * a.ci_high, 1)} %)` +
    (r.checkpoint && r.checkpoint.file ? ' · checkpoint ' + r.checkpoint.file : '');
  const t = $('eval-tasks');
  t.innerHTML = '';
  t.append(el('tr', {}, ...['task', 'category', 'success', 'episodes', '95 % CI', 'mean steps'].map((h) => el('th', { text: h }))));
  for (const k of r.tasks) {
    const bar = el('span', { style: `display:inline-block;height:9px;background:#5ccf7d;width:${Math.round(120 * k.success_rate)}px;margin-right:6px` });
    t.append(el('tr', {}, el('td', { text: k.task }), el('td', { text: k.category || '' }),
      el('td', {}, bar, fmt(100 * k.success_rate, 1) + ' %'), el('td', { class: 'num', text: k.successes + '/' + k.episodes }),
      el('td', { text: fmt(100 * k.ci_low, 1) + '–' + fmt(100 * k.ci_high, 1) + ' %' }), el('td', { class: 'num', text: fmt(k.mean_steps, 1) })));
  }
  const media = $('eval-media');
  media.innerHTML = '';
  const rec = sources.find((x) => x.kind === 'dataset' && x.path === (s.path === '.' ? 'recordings' : s.path + '/recordings'));
  const recorded = {};  // "<task>_<seed>" -> episode index in the recordings
  const openRecording = (index) => {
    $('source-select').value = rec.id;
    openSource(rec.id, new URLSearchParams(index === undefined ? '' : `episode=${index}&step=0`));
  };
  if (rec) {
    const a = el('a', { href: `#source=${rec.id}`, text: 'Step through the recorded rollouts (cameras, 3D, predicted chunks) →' });
    a.onclick = (ev) => { ev.preventDefault(); openRecording(); };
    media.append(el('p', {}, a));
    try {
      const page = await api('ds/' + rec.id + '/episodes', { limit: 500 });
      for (const e of page.episodes) recorded[e.key] = e.index;
    } catch (e) { /* shown in the error bar */ }
  }
  // One row per saved rollout: the animated RGB of each camera, then the picture strips.
  for (const m of r.media) {
    const row = el('div', { class: 'rollout' }, el('div', { class: m.success ? 'ok' : 'fail', text: `${m.task} · seed ${m.seed} · ${m.success ? 'success' : 'failure'}` }));
    const pics = el('div', { class: 'row' });
    const files = m.files.filter((f) => f.endsWith('.gif')).concat(m.files.filter((f) => f.endsWith('.png')));
    for (const f of files) {
      pics.append(el('figure', {}, el('img', { class: f.endsWith('.gif') ? 'gif' : 'strip', src: apiUrl('file/' + s.id, { path: f }), alt: f }),
        el('figcaption', { class: 'muted', text: f.split('/').pop() })));
    }
    row.append(pics);
    media.append(row);
  }
  const draw = () => {
    const want = $('eval-filter').value;
    const et = $('eval-episodes');
    et.innerHTML = '';
    et.append(el('tr', {}, ...['task', 'seed', 'success', 'steps', 'seconds', ''].map((h) => el('th', { text: h }))));
    let shown = 0;
    for (const e of r.episodes) {
      if (want !== '' && (+e.success) !== +want) continue;
      shown++;
      const index = recorded[e.task + '_' + e.seed];
      const link = el('td', {});
      if (index !== undefined) {
        const a = el('a', { href: '#', text: 'recording →' });
        a.onclick = (ev) => { ev.preventDefault(); openRecording(index); };
        link.append(a);
      }
      et.append(el('tr', {}, el('td', { text: e.task }), el('td', { class: 'num', text: e.seed }),
        el('td', { class: e.success ? 'ok' : 'fail', text: e.success ? 'success' : 'failure' }),
        el('td', { class: 'num', text: e.steps }), el('td', { class: 'num', text: fmt(e.seconds, 2) }), link));
    }
    status.eval = { episodes: r.episodes.length, shown, tasks: r.tasks.length, media: r.media.length,
                    success_rate: a.success_rate, recorded: Object.keys(recorded).length };
    publish();
  };
  $('eval-filter').onchange = draw;
  draw();
}

// ---------------------------------------------------------------- wiring
function wire() {
  $('scrubber').oninput = () => setStep(+$('scrubber').value);
  $('play').onclick = togglePlay;
  $('step-back').onclick = () => { stopPlaying(); setStep(ds.step - 1); };
  $('step-fwd').onclick = () => { stopPlaying(); setStep(ds.step + 1); };
  document.addEventListener('keydown', (ev) => {
    if (ev.target.tagName === 'INPUT' && ev.target.type !== 'range') return;
    if (!ds.episode || $('dataset-view').hidden) return;
    if (ev.key === 'ArrowRight') { stopPlaying(); setStep(ds.step + 1); ev.preventDefault(); }
    if (ev.key === 'ArrowLeft') { stopPlaying(); setStep(ds.step - 1); ev.preventDefault(); }
    if (ev.key === ' ') { togglePlay(); ev.preventDefault(); }
    if (ev.key === 'Home') setStep(0);
    if (ev.key === 'End') setStep(ds.episode.num_steps - 1);
  });
  let timer = null;
  const refilter = () => { clearTimeout(timer); timer = setTimeout(() => { ds.offset = 0; loadEpisodes().catch(() => {}); }, 200); };
  for (const id of ['f-task', 'f-text', 'f-min', 'f-max', 'f-success']) $(id).addEventListener('input', refilter);
  $('filters').onsubmit = (ev) => ev.preventDefault();
  $('page-prev').onclick = () => { ds.offset = Math.max(0, ds.offset - PAGE); loadEpisodes().catch(() => {}); };
  $('page-next').onclick = () => { ds.offset += PAGE; loadEpisodes().catch(() => {}); };
  $('cloud-kind').onchange = () => loadScene(ds.step);
  $('show-frusta').onchange = () => loadScene(ds.step);
  $('show-ee').onchange = () => loadScene(ds.step);
  $('point-size').oninput = () => {
    if (scene.points) { scene.points.material.size = +$('point-size').value / 300; scene.renderer.render(scene.three, scene.camera); }
  };
  $('verify').onclick = async () => {
    const poll = async () => {
      const v = await api('ds/' + ds.id + '/verify');
      $('verify-status').textContent = v.state === 'done'
        ? (v.problem_count ? `${v.problem_count} problems: ` + v.problems.slice(0, 5).join('; ') : `all ${v.chunks_total} chunks verified`)
        : `verifying ${v.chunks_done}/${v.chunks_total} chunks…`;
      status.verify = v;
      publish();
      if (v.state !== 'done') setTimeout(poll, 500);
    };
    poll().catch(() => {});
  };
  window.addEventListener('resize', () => { if (ds.episode) { drawTimeline(); drawPlots(); } });
}

wire();
initScene();
loadSources().catch(() => {}).finally(publish);
