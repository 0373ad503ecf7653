// The operator's station page. No build step: plain browser JavaScript.
'use strict';
const params = new URLSearchParams(location.search);
const token = params.get('token');
let session = null;          // set once this page controls the arm
let status = null;
let picks = [];              // features clicked on the teaching view
let framesShown = 0;
window.station = { framesShown: () => framesShown, picks: () => picks, session: () => session,
  lastError: null, lastReply: null };

function headers() {
  const h = { 'content-type': 'application/json' };
  if (token) h['x-station-token'] = token;
  if (session) h['x-station-session'] = session;
  return h;
}
function withToken(url) { return token ? url + (url.includes('?') ? '&' : '?') + 'token=' + encodeURIComponent(token) : url; }

async function post(path, body) {
  const r = await fetch(path, { method: 'POST', headers: headers(), body: JSON.stringify(body || {}) });
  let j = {};
  try { j = await r.json(); } catch (e) { j = { error: 'no reply' }; }
  if (!r.ok) {
    window.station.lastError = j.error || ('HTTP ' + r.status);
    say('refused: ' + window.station.lastError, true);
  } else {
    window.station.lastReply = j;
    if (j.message) say(j.message);
  }
  return { ok: r.ok, status: r.status, body: j };
}
function say(text, bad) {
  const m = document.getElementById('message');
  m.textContent = text;
  m.style.color = bad ? '#c62828' : '';
}
function cmd(path, extra) { return post(path, Object.assign({ session: session || '' }, extra || {})); }

// The emergency stop: always there, also on Space and Esc; from any page.
function estop() {
  window.station.estopAt = Date.now();   // when the operator pressed it (the tests time from it)
  post('api/estop', {});
}
document.getElementById('estop').addEventListener('click', estop);
document.addEventListener('keydown', (e) => {
  if (e.code === 'Space' || e.key === ' ' || e.key === 'Escape') {
    if (e.target && e.target.tagName === 'INPUT') return;
    e.preventDefault();
    estop();
  }
});

document.getElementById('claim').addEventListener('click', async () => {
  const r = await post('api/claim', {});
  if (r.ok) { session = r.body.session; say('this page controls the arm'); }
});
window.addEventListener('pagehide', () => {
  if (session) navigator.sendBeacon && navigator.sendBeacon(withToken('api/release'),
    new Blob([JSON.stringify({ session })], { type: 'application/json' }));
});
// The heartbeat: without it for 500 ms while the arm moves, the arm stops.
setInterval(() => { if (session) post('api/heartbeat', { session }); }, 100);

document.getElementById('run').addEventListener('click', () => cmd('api/run', { duration_s: 60 }));
document.getElementById('stop').addEventListener('click', () => cmd('api/stop'));
document.getElementById('clear').addEventListener('click', async () => {
  const faults = (status ? status.joints : []).filter(j => j.fault).map(j => 'joint ' + j.joint + ' (' + j.name + '): ' + j.fault);
  const list = faults.length ? faults.join('\n') : 'no latched fault seen at the last read';
  if (!window.confirm('Clear every board\'s latched faults?\n' + list + '\nCheck the arm first.')) return;
  const r = await cmd('api/clear');
  if (r.ok) say('cleared: ' + r.body.cleared.join('; '));
});
document.getElementById('view').addEventListener('click', async () => {
  picks = [];
  const r = await cmd('api/teach/view');
  if (r.ok) say('view taken: click the features, or use the ' + r.body.suggested.length + ' suggested');
});
document.getElementById('accept').addEventListener('click', () => {
  picks = (status && status.suggested || []).map(p => [p[0], p[1]]);
  draw();
});
document.getElementById('reset-picks').addEventListener('click', () => { picks = []; draw(); });
document.getElementById('save').addEventListener('click', () => cmd('api/teach/save', { features: picks }));
document.getElementById('camera').addEventListener('click', (e) => {
  const img = e.target, r = img.getBoundingClientRect();
  const w = status ? status.image.width : 640, h = status ? status.image.height : 480;
  picks.push([(e.clientX - r.left) * w / r.width, (e.clientY - r.top) * h / r.height]);
  draw();
});

// The camera: the next frame as soon as the last one is shown (the station holds the request
// until a newer frame than the one shown exists).
const img = document.getElementById('camera');
let seq = 0, fpsCount = 0;
async function frames() {
  for (;;) {
    try {
      const r = await fetch(withToken('api/frame.jpg?after=' + seq), { headers: headers() });
      const n = Number(r.headers.get('x-frame-seq') || 0);
      if (r.ok && n > seq) {
        const url = URL.createObjectURL(await r.blob());
        await new Promise((done) => { img.onload = done; img.onerror = done; img.src = url; });
        if (img.dataset.url) URL.revokeObjectURL(img.dataset.url);
        img.dataset.url = url;
        seq = n; framesShown++; fpsCount++;
      } else {
        await new Promise((done) => setTimeout(done, 200));
      }
    } catch (e) {
      await new Promise((done) => setTimeout(done, 500));
    }
  }
}
setInterval(() => { document.getElementById('fps').textContent = fpsCount; fpsCount = 0; }, 1000);
frames();

function svg(tag, attrs) {
  const e = document.createElementNS('http://www.w3.org/2000/svg', tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  return e;
}
function draw() {
  const o = document.getElementById('overlay');
  o.innerHTML = '';
  if (!status) return;
  o.setAttribute('viewBox', '0 0 ' + status.image.width + ' ' + status.image.height);
  for (const d of status.desired) {
    o.appendChild(svg('path', { d: `M${d.u - 8} ${d.v}h16M${d.u} ${d.v - 8}v16`, stroke: '#42a5f5', 'stroke-width': 2 }));
  }
  for (const f of status.features) {
    if (f.lost) o.appendChild(svg('path', { d: `M${f.u - 7} ${f.v - 7}l14 14M${f.u + 7} ${f.v - 7}l-14 14`, stroke: '#e53935', 'stroke-width': 3, class: 'lost-mark' }));
    else o.appendChild(svg('circle', { cx: f.u, cy: f.v, r: 7, fill: 'none', stroke: '#66bb6a', 'stroke-width': 2, class: 'tracked-mark' }));
  }
  for (const p of picks) {
    o.appendChild(svg('rect', { x: p[0] - 5, y: p[1] - 5, width: 10, height: 10, fill: 'none', stroke: '#ff9800', 'stroke-width': 2, transform: `rotate(45 ${p[0]} ${p[1]})` }));
  }
}

function plot() {
  const c = document.getElementById('error-plot'), g = c.getContext('2d');
  g.clearRect(0, 0, c.width, c.height);
  const h = status.history;
  if (!h.length) return;
  const t1 = status.clock_s, t0 = t1 - 60;
  const emax = Math.max(5, ...h.map(p => p[1]));
  g.strokeStyle = '#999'; g.beginPath(); g.moveTo(0, c.height - 1); g.lineTo(c.width, c.height - 1); g.stroke();
  g.strokeStyle = '#1565c0'; g.beginPath();
  h.forEach((p, i) => {
    const x = (p[0] - t0) / 60 * c.width, y = c.height - p[1] / emax * (c.height - 10);
    if (i) g.lineTo(x, y); else g.moveTo(x, y);
  });
  g.stroke();
  g.fillStyle = '#333'; g.fillText(emax.toFixed(0) + ' px', 4, 10);
}

function fmt(x, d) { return (x === null || x === undefined) ? '–' : Number(x).toFixed(d); }
function render() {
  const s = status;
  document.getElementById('activity').textContent = s.activity;
  document.getElementById('last-end').textContent = s.last_end ? '(last: ' + (s.last_end.kind || '') + (s.last_end.what ? ': ' + s.last_end.what : '') + ')' : '';
  document.getElementById('station-message').textContent = s.message ? 'station: ' + s.message : '';
  document.getElementById('error-now').textContent = fmt(s.error_px, 2);
  const ctl = document.getElementById('control');
  ctl.textContent = s.control.you ? 'this page controls the arm' : (s.control.claimed ? 'watching: another page controls the arm' : 'watching: nobody controls the arm');
  document.getElementById('claim').disabled = !!s.control.you;
  const tb = document.querySelector('#joints tbody');
  if (tb.children.length !== s.joints.length) {
    tb.innerHTML = '';
    for (const j of s.joints) {
      const tr = document.createElement('tr');
      tr.innerHTML = `<td>${j.joint} ${j.name}</td><td class="a"></td><td class="s"></td><td class="v"></td><td class="d"></td>` +
        `<td>${j.limits_deg[0]} … ${j.limits_deg[1]}</td><td class="fault"></td>` +
        `<td><button class="act jog" data-joint="${j.joint}" data-dir="-1" id="jog-${j.joint}-minus">−</button>` +
        `<button class="act jog" data-joint="${j.joint}" data-dir="1" id="jog-${j.joint}-plus">+</button></td>`;
      tb.appendChild(tr);
    }
    tb.querySelectorAll('button.jog').forEach(b => b.addEventListener('click', () => {
      const step = Number(document.getElementById('step').value);
      cmd('api/jog', { joint: Number(b.dataset.joint), by_deg: step * Number(b.dataset.dir) });
    }));
  }
  s.joints.forEach((j, i) => {
    const tr = tb.children[i];
    tr.querySelector('.a').textContent = fmt(j.angle_deg, 2);
    tr.querySelector('.s').textContent = fmt(j.speed_deg_s, 2);
    tr.querySelector('.v').textContent = fmt(j.volts, 2);
    tr.querySelector('.d').textContent = fmt(j.duty * 100, 1) + ' %';
    tr.querySelector('.fault').textContent = j.fault || '';
  });
  const b = s.bus;
  document.getElementById('bus').textContent = `${b.port}: ${fmt(b.rate_hz, 0)} cycles/s, ${b.cycles} cycles, ${b.errors} errors, ${b.timeouts} timeouts` + (b.unanswered.length ? `, silent: ${b.unanswered.join(', ')}` : '');
  document.getElementById('log').href = withToken('api/log');
  draw();
  plot();
}
async function poll() {
  try {
    const r = await fetch(withToken('api/status'), { headers: headers() });
    if (r.ok) { status = await r.json(); render(); }
  } catch (e) { /* the station restarts or the network drops: keep polling */ }
  setTimeout(poll, 100);
}
poll();
