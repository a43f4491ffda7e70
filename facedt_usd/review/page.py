"""The run's review page: one self-contained ``review/index.html``.

Everything the page needs is inside the file (CSS, script, the run's figures as JSON) except the
images, which are the PNGs beside it, linked by relative paths: a run with 57 shapes on two
targets has 114 shape images of ~100 kB, which inlined as base64 would make a 15 MB page that
the browser must parse before showing anything; as files they load lazily as the grid scrolls,
other tools (an image viewer, a ticket) can use them, and the page still opens from ``file://``
with no server and no network as long as the ``review`` folder is kept together.

The page shows: the run (command, input, exit code, error), the faces (role, view used,
confidence, landmark image with index labels that a switch hides), the findings, and per target
a grid of every shape that sorts (source order, name, max displacement, moving points, status,
lid closure, lip seal, crossing depth) and filters (status, name); the address may carry the
view (``index.html#sort=maxdisp&show=warning&name=blink&labels=0``; ``open=<shape>`` opens that
shape's image enlarged). The per-shape self-checks
are read from ``report["targets"][t]["shapes"][s]["checks"]`` when a run has them
(``eye_left`` / ``eye_right`` / ``lips``: ``closure``, ``source_closure``, ``crossing_mm``;
``status``; ``warnings``); any of them may be absent or null, the page then shows "-".
"""

from __future__ import annotations

import html
import json
import math

from facedt_usd.outputs import replacing

__all__ = ["render_page", "write_page"]

_CSS = """
*{box-sizing:border-box}body{margin:0;font:14px/1.4 system-ui,-apple-system,Segoe UI,Roboto,
sans-serif;background:#1e1f22;color:#e6e6e6}header{padding:14px 20px;background:#2a2c30;
border-bottom:1px solid #3a3c40}h1{font-size:19px;margin:0 0 4px}h2{font-size:16px;margin:22px 0
8px}section{padding:0 20px 10px}table{border-collapse:collapse;margin:6px 0}td,th{padding:4px 10px;
border-bottom:1px solid #3a3c40;text-align:left;vertical-align:top}th{color:#aab}.muted{color:#99a}
.err{background:#5a2626;padding:8px 12px;border-radius:4px;margin:8px 0}.sev-warning{color:#ffc45e}
.sev-error{color:#ff7a7a}.sev-info{color:#9ab}.faces{display:flex;flex-wrap:wrap;gap:16px}
.face{background:#2a2c30;border-radius:6px;padding:10px;width:540px}.face img{width:100%;
cursor:zoom-in;border-radius:3px;display:block}.controls{display:flex;flex-wrap:wrap;gap:12px;
align-items:center;margin:8px 0 12px}select,input{background:#2a2c30;color:#e6e6e6;border:1px solid
#4a4c50;border-radius:4px;padding:4px 6px}.grid{display:grid;grid-template-columns:repeat(auto-fill,
minmax(380px,1fr));gap:12px}.card{background:#2a2c30;border-radius:6px;padding:8px;border-left:4px
solid #555}.card.ok{border-left-color:#4caf50}.card.warning{border-left-color:#ffb020}.card img{
width:100%;cursor:zoom-in;display:block;border-radius:3px;background:#282828;aspect-ratio:796/368}
.card .name{font-weight:600}.badge{display:inline-block;padding:0 6px;border-radius:8px;font-size:12px;
margin-left:6px}.badge.ok{background:#2e5e31}.badge.warning{background:#7a5a10}.badge.none{
background:#444}.checks{font-size:12px;color:#bbc;margin-top:3px}.checks b{color:#e6e6e6}.checks span{display:block}
.warn{color:#ffc45e;font-size:12px}#lightbox{position:fixed;inset:0;background:rgba(0,0,0,.88);
display:none;align-items:center;justify-content:center;z-index:9;cursor:zoom-out}#lightbox img{
width:min(96vw,1800px);height:auto;max-height:92vh;object-fit:contain}#lightbox .cap{position:absolute;bottom:8px;
left:0;right:0;text-align:center;color:#ccc}.count{color:#aab}
"""

_JS = r"""
(function(){
const D = JSON.parse(document.getElementById('run-data').textContent);
const lb = document.getElementById('lightbox'), lbImg = lb.querySelector('img'),
      lbCap = lb.querySelector('.cap');
function enlarge(src, cap){ lbImg.src = src; lbCap.textContent = cap || ''; lb.style.display = 'flex'; }
lb.addEventListener('click', () => { lb.style.display = 'none'; lbImg.removeAttribute('src'); });
document.addEventListener('keydown', e => { if (e.key === 'Escape') lb.click(); });
function el(tag, cls, text){ const e = document.createElement(tag); if (cls) e.className = cls;
  if (text !== undefined && text !== null) e.textContent = text; return e; }
function num(v, d){ return (typeof v === 'number' && isFinite(v)) ? v.toFixed(d) : '-'; }
// landmark images: labels on by default, one switch for all faces
const sw = document.getElementById('labels');
function setLabels(){ document.querySelectorAll('img.lmk').forEach(i => {
  const s = sw.checked ? i.dataset.labels : i.dataset.plain; if (s) i.src = s; }); }
sw.addEventListener('change', setLabels);
document.querySelectorAll('img.lmk').forEach(i => i.addEventListener('click',
  () => enlarge(i.src, i.alt)));
const REGIONS = ['eye_left', 'eye_right', 'lips'];
function checksOf(s){ const c = (s && typeof s.checks === 'object' && s.checks) ? s.checks : null; return c; }
function status(s){ const c = checksOf(s); const st = c && c.status;
  return (st === 'ok' || st === 'warning') ? st : 'none'; }
function closure(s, r){ const c = checksOf(s); const g = c && c[r];
  return (g && typeof g.closure === 'number') ? g.closure : null; }
function crossing(s){ const c = checksOf(s); if (!c) return null; let m = null;
  REGIONS.forEach(r => { const g = c[r]; if (g && typeof g.crossing_mm === 'number')
    m = (m === null) ? g.crossing_mm : Math.max(m, g.crossing_mm); }); return m; }
const RANK = {warning: 0, none: 1, ok: 2};
const KEYS = {
  order: s => s.order, name: s => s.name.toLowerCase(),
  maxdisp: s => -(s.max_displacement_mm ?? -1), moving: s => -(s.moving_points ?? -1),
  status: s => RANK[status(s)],
  eye_left: s => closure(s, 'eye_left'), eye_right: s => closure(s, 'eye_right'),
  lips: s => closure(s, 'lips'), crossing: s => { const c = crossing(s); return c === null ? null : -c; },
};
function cmp(k){ return (a, b) => { const x = KEYS[k](a), y = KEYS[k](b);
  if (x === null && y === null) return a.order - b.order; if (x === null) return 1; if (y === null) return -1;
  if (x < y) return -1; if (x > y) return 1; return a.order - b.order; }; }
function card(t, s){
  const st = status(s), c = el('div', 'card ' + st);
  const img = el('img'); img.loading = 'lazy'; img.alt = t.prim + ' ' + s.name;
  if (s.image) { img.src = s.image; img.addEventListener('click', () => enlarge(s.image, img.alt)); }
  c.appendChild(img);
  const head = el('div'); head.appendChild(el('span', 'name', s.name));
  head.appendChild(el('span', 'badge ' + st, st === 'none' ? 'no checks' : st)); c.appendChild(head);
  c.appendChild(el('div', 'checks', 'max ' + num(s.max_displacement_mm, 2) + ' mm \u00b7 ' +
    (s.moving_points ?? '-') + ' moving points'));
  if (s.existing === 'kept') c.appendChild(el('div', 'warn', 'not authored: the target keeps its own ' +
    s.name + ' (output.existing_shapes = keep); the image shows the transfer'));
  if (s.existing === 'replaced') c.appendChild(el('div', 'checks', 'replaces the target\'s own ' +
    s.name + ' (output.existing_shapes = replace)'));
  const ch = checksOf(s);
  if (ch) { const line = el('div', 'checks'); REGIONS.forEach(r => { const g = ch[r];
      if (!g || typeof g !== 'object') return;
      const span = el('span'); span.appendChild(el('b', null, r.replace('_', ' ') + ' '));
      span.appendChild(document.createTextNode('closure ' + num(g.closure, 2) + ' (source ' +
        num(g.source_closure, 2) + '), crossing ' + num(g.crossing_mm, 2) + ' mm   '));
      line.appendChild(span); });
    c.appendChild(line);
    (Array.isArray(ch.warnings) ? ch.warnings : []).forEach(w => c.appendChild(el('div', 'warn', '\u26a0 ' + w)));
  }
  return c;
}
// the view can be given in the address: index.html#sort=maxdisp&show=warning&name=blink&labels=0
const H = new URLSearchParams(location.hash.slice(1));
if (H.get('labels') === '0') { sw.checked = false; setLabels(); }
D.targets.forEach((t, ti) => {
  const root = document.getElementById('target-' + ti);
  const grid = root.querySelector('.grid'), sortSel = root.querySelector('.sort'),
        filt = root.querySelector('.filter'), text = root.querySelector('.text'),
        count = root.querySelector('.count');
  function draw(){
    const q = text.value.trim().toLowerCase();
    const rows = t.shapes.filter(s => (filt.value === 'all' || status(s) === filt.value)
      && (!q || s.name.toLowerCase().includes(q))).sort(cmp(sortSel.value));
    grid.replaceChildren(...rows.map(s => card(t, s)));
    count.textContent = rows.length + ' of ' + t.shapes.length + ' shapes';
  }
  if (H.has('sort') && KEYS[H.get('sort')]) sortSel.value = H.get('sort');
  if (H.has('show')) filt.value = H.get('show');
  if (H.has('name')) text.value = H.get('name');
  [sortSel, filt].forEach(e => e.addEventListener('change', draw));
  text.addEventListener('input', draw);
  draw();
  const o = H.get('open'), hit = o && t.shapes.find(s => s.name === o && s.image);
  if (hit) enlarge(hit.image, t.prim + ' ' + hit.name);
});
document.body.dataset.ready = '1';
})();
"""


def _plain(obj):
    """JSON-ready copy: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _plain(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _e(v) -> str:
    return html.escape("" if v is None else str(v), quote=True)


def _faces_html(faces: list) -> str:
    out = ['<div class="faces">']
    for f in faces:
        img = ""
        if f.get("image"):
            img = (f'<img class="lmk" src="{_e(f["image"])}" data-labels="{_e(f["image"])}" '
                   f'data-plain="{_e(f.get("image_plain") or f["image"])}" '
                   f'alt="{_e(f["prim"])}">')
        rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in f["facts"])
        out.append(f'<div class="face"><div class="name"><b>{_e(f["prim"])}</b> '
                   f'<span class="muted">{_e(f.get("role"))}</span></div>{img}'
                   f'<table>{rows}</table></div>')
    out.append("</div>")
    return "".join(out)


def _findings_html(findings: list) -> str:
    if not findings:
        return '<p class="muted">No findings.</p>'
    rows = "".join(
        f'<tr><td class="sev-{_e(f.get("severity"))}">{_e(f.get("severity"))}</td>'
        f'<td>{_e(f.get("stage"))}</td><td>{_e(f.get("prim"))}</td>'
        f'<td>{_e(f.get("message"))}</td></tr>' for f in findings)
    return ("<table><tr><th>severity</th><th>stage</th><th>prim</th><th>message</th></tr>"
            f"{rows}</table>")


_SORTS = (("order", "source order"), ("name", "name"), ("maxdisp", "max displacement"),
          ("moving", "moving points"), ("status", "status (warnings first)"),
          ("eye_left", "left lid closure (lowest first)"),
          ("eye_right", "right lid closure (lowest first)"),
          ("lips", "lip seal (lowest first)"), ("crossing", "crossing depth (deepest first)"))
_FILTERS = (("all", "all"), ("warning", "warnings"), ("ok", "ok"), ("none", "no checks"))


def _target_html(i: int, t: dict) -> str:
    sorts = "".join(f'<option value="{k}">{_e(v)}</option>' for k, v in _SORTS)
    filters = "".join(f'<option value="{k}">{_e(v)}</option>' for k, v in _FILTERS)
    facts = " \u00b7 ".join(f"{_e(k)} {_e(v)}" for k, v in t.get("facts", []))
    return (f'<section id="target-{i}"><h2>Target {_e(t["prim"])}</h2>'
            f'<div class="muted">{facts}</div>'
            f'<div class="controls"><label>sort <select class="sort">{sorts}</select></label>'
            f'<label>show <select class="filter">{filters}</select></label>'
            f'<label>name <input class="text" type="search" placeholder="filter"></label>'
            f'<span class="count"></span></div><div class="grid"></div></section>')


def render_page(data: dict) -> str:
    """HTML text of the page.

    data : {"title": str, "run": [(label, value)], "error": str or None,
            "faces": [{"prim", "role", "image", "image_plain", "facts": [(k, v)]}],
            "findings": [finding dicts], "targets": [{"prim", "facts": [(k, v)],
            "shapes": [{"name", "order", "image", "max_displacement_mm", "moving_points",
            "checks", "existing"}]}]}
    """
    run = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in data["run"])
    err = f'<div class="err">{_e(data["error"])}</div>' if data.get("error") else ""
    targets = "".join(_target_html(i, t) for i, t in enumerate(data["targets"]))
    script_data = {"targets": [{"prim": t["prim"], "shapes": t["shapes"]}
                               for t in data["targets"]]}
    blob = json.dumps(_plain(script_data), sort_keys=True, allow_nan=False).replace("</", "<\\/")
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        f"<title>{_e(data['title'])}</title>"
        "<meta name=\"viewport\" content=\"width=device-width,initial-scale=1\">"
        f"<style>{_CSS}</style></head><body>"
        f"<header><h1>{_e(data['title'])}</h1><table>{run}</table>{err}</header>"
        "<section><h2>Faces and landmarks</h2>"
        "<label><input type=\"checkbox\" id=\"labels\" checked> index labels</label>"
        f"{_faces_html(data['faces'])}</section>"
        f"<section><h2>Findings</h2>{_findings_html(data['findings'])}</section>"
        f"{targets}"
        "<div id=\"lightbox\"><img alt=\"\"><div class=\"cap\"></div></div>"
        f"<script type=\"application/json\" id=\"run-data\">{blob}</script>"
        f"<script>{_JS}</script></body></html>\n")


def write_page(path, data: dict) -> None:
    """Write :func:`render_page` to ``path`` (temporary file in the same folder, renamed)."""
    with replacing(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(render_page(data))
