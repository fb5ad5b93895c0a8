"""OUT/index.html: an evaluation to look at in a browser, static (no server, no network).

The summary (DS, RC, IS with their spread over seeds, failed runs, the per-km rates), a
table of every (route, seed) run that sorts by any column when its header is clicked,
and per run its picture (``routes/KEY.png``), its video when there is one
(``videos/KEY.mp4``) and a link to its record (``records/KEY.json``). Paths are relative,
so the folder can be moved or served as it is.
"""

from __future__ import annotations

import html
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from networks.files import atomic_write_text

PAGE = "index.html"
COUNTS = ("collision_pedestrian", "collision_vehicle", "collision_static", "red_light",
          "stop_sign", "outside_lanes", "route_deviation", "agent_blocked", "route_timeout")
STYLE = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 24px; color: #222; }
h1 { font-size: 20px; } h2 { font-size: 16px; margin-top: 28px; }
table { border-collapse: collapse; font-size: 13px; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: right; }
th { background: #f0f0f0; cursor: pointer; user-select: none; }
th.sorted-up::after { content: " \\25B2"; } th.sorted-down::after { content: " \\25BC"; }
td.text, th.text { text-align: left; }
tr.failed td { background: #fde8e8; }
.cards { display: flex; flex-wrap: wrap; gap: 16px; }
.card { border: 1px solid #ddd; padding: 8px; max-width: 520px; }
.card img, .card video { max-width: 500px; display: block; margin-top: 6px; }
.summary td:first-child { text-align: left; }
"""
SORT_SCRIPT = """
document.querySelectorAll("table.sortable th").forEach(function (th, column) {
  th.addEventListener("click", function () {
    var table = th.closest("table"), body = table.tBodies[0];
    var up = !th.classList.contains("sorted-up");
    table.querySelectorAll("th").forEach(function (h) {
      h.className = h.className.replace(/ ?sorted-(up|down)/g, "");
    });
    th.className += up ? " sorted-up" : " sorted-down";
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = a.cells[column].dataset.value, y = b.cells[column].dataset.value;
      var nx = parseFloat(x), ny = parseFloat(y);
      var order = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
      return up ? order : -order;
    });
    rows.forEach(function (row) { body.appendChild(row); });
  });
});
// index.html#sort=DS (or #sort=-DS, descending) opens the table sorted by that column
var wanted = /sort=(-?)([^&]+)/.exec(decodeURIComponent(location.hash));
if (wanted) {
  document.querySelectorAll("table.sortable th").forEach(function (th) {
    if (th.textContent === wanted[2]) { th.click(); if (wanted[1]) { th.click(); } }
  });
}
// say which pictures and videos failed to load (files moved or deleted)
window.addEventListener("load", function () {
  var images = Array.prototype.slice.call(document.images);
  var missing = images.filter(function (img) { return !img.complete || img.naturalWidth === 0; });
  var videos = Array.prototype.slice.call(document.querySelectorAll("video"));
  function show() {
    var playable = videos.filter(function (v) { return v.readyState >= 1 && v.duration > 0; });
    var failed = videos.filter(function (v) { return v.error; });
    var text = missing.length ? missing.length + " of " + images.length + " pictures did not load"
                              : "all " + images.length + " pictures loaded";
    if (videos.length) {
      text += "; " + playable.length + " of " + videos.length + " videos playable";
      if (failed.length) { text += " (" + failed.length + " failed)"; }
    }
    document.getElementById("media-status").textContent = text;
  }
  videos.forEach(function (v) {
    v.addEventListener("loadedmetadata", show); v.addEventListener("error", show, true);
  });
  show();
});
"""


def _cell(value: Any, text: bool = False) -> str:
    if isinstance(value, float):
        shown = f"{value:.1f}"
    elif value is None:
        shown = ""
    else:
        shown = str(value)
    cls = ' class="text"' if text else ""
    return f'<td{cls} data-value="{html.escape(shown, quote=True)}">{html.escape(shown)}</td>'


def _summary_rows(summary: Mapping[str, Any]) -> list[str]:
    rows = []
    for key, name in (("driving_score", "driving score DS"), ("route_completion",
                      "route completion RC"), ("infraction_score", "infraction score IS")):
        rows.append(f"<tr><td>{name}</td><td>{summary[key]:.1f} &plusmn; "
                    f"{summary.get(key + '_std', 0.0):.1f} %</td></tr>")
    failed = summary.get("failed_runs", {}).get("count", 0)
    rows.append(f"<tr><td>route runs</td><td>{summary.get('routes_total', 0)} "
                f"({failed} failed, each DS 0)</td></tr>")
    rows.append(f"<tr><td>km driven per seed</td><td>{summary.get('km_driven', 0.0):.2f}</td></tr>")
    for kind, rate in sorted(summary.get("per_km", {}).items()):
        shown = "n/a" if rate != rate else f"{rate:.2f}"  # NaN: nothing driven
        rows.append(f"<tr><td>{html.escape(kind.replace('_', ' '))} per km</td>"
                    f"<td>{shown}</td></tr>")
    return rows


def write_page(out: Path, summary: Mapping[str, Any], run: Mapping[str, Any]) -> Path:
    """Write OUT/index.html from the summary, the run's settings (run.json) and the files
    beside them; returns its path."""
    runs = summary.get("routes", [])
    head = ["route", "seed", "status", "DS", "RC", "IS", "end", *[c.replace("_", " ")
                                                                   for c in COUNTS], "record"]
    body = []
    for row in runs:
        key = str(row["key"])
        failed = row.get("status") != "ok"
        record = f"records/{key}.json"
        cells = [_cell(row.get("route_id"), True), _cell(row.get("seed")),
                 _cell(row.get("status"), True),
                 *(_cell(row.get(k)) for k in ("driving_score", "route_completion",
                                               "infraction_score")),
                 _cell(row.get("end_reason") or row.get("error"), True),
                 *(_cell(row.get(c)) for c in COUNTS),
                 f'<td class="text" data-value="{html.escape(key)}">'
                 f'<a href="{html.escape(record)}">{html.escape(key)}.json</a></td>']
        body.append(f'<tr id="row-{html.escape(key)}"{" class=failed" if failed else ""}>'
                    + "".join(cells) + "</tr>")
    cards = []
    for row in runs:
        key = str(row["key"])
        end = row.get("end_reason") or row.get("status")
        parts = [f'<div class="card" id="run-{html.escape(key)}">'
                 f'<b>{html.escape(str(row.get("route_id")))}</b> seed '
                 f'{html.escape(str(row.get("seed")))}: {html.escape(str(end))}']
        if isinstance(row.get("driving_score"), float):
            parts.append(f" &middot; DS {row['driving_score']:.1f}")
        if (out / "routes" / f"{key}.png").is_file():
            parts.append(f'<a href="routes/{html.escape(key)}.png"><img loading="lazy" '
                         f'src="routes/{html.escape(key)}.png" alt="route {html.escape(key)}"></a>')
        if (out / "videos" / f"{key}.mp4").is_file():
            parts.append(f'<video controls preload="metadata" src="videos/{html.escape(key)}.mp4">'
                         "</video>")
        parts.append("</div>")
        cards.append("".join(parts))
    title = f"Evaluation of {summary.get('agent', 'an agent')}"
    routes_file = run.get("routes") or ""
    page = "\n".join([
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p>{html.escape(str(routes_file))} &middot; seeds "
        f"{html.escape(', '.join(str(s) for s in sorted({r['seed'] for r in runs})))} &middot; "
        '<a href="summary.json">summary.json</a> &middot; <a href="routes.csv">routes.csv</a>'
        "</p>",
        '<table class="summary">', *_summary_rows(summary), "</table>",
        "<h2>Route runs</h2><p>Click a column to sort by it.</p>",
        '<table class="sortable" id="runs"><thead><tr>'
        + "".join(f'<th class="{"text" if h in ("route", "status", "end", "record") else ""}">'
                  f"{html.escape(h)}</th>" for h in head)
        + "</tr></thead><tbody>", *body, "</tbody></table>",
        '<h2>Pictures and videos</h2><p id="media-status"></p>', '<div class="cards">',
        *cards, "</div>",
        f"<script>{SORT_SCRIPT}</script>", "</body></html>", ""])
    path = out / PAGE
    atomic_write_text(path, page)
    return path
