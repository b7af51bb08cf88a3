"""``report.html``: the calibration report as one self-contained page (no server, nothing fetched).

The page holds the summary table (each homography's error on the held-out boards and the check scenes),
the cameras' intrinsics, the rig pose, the warnings in plain words, the report's plots (PNG, embedded as
base64) and, for every held-out pair and check scene whose images are still on disk, an interactive
overlay: the RGB image warped into the undistorted thermal frame over the thermal image, with a
swipe / blend slider and zoom (buttons, mouse wheel, drag to pan). Held-out boards are warped through
their own plane (from R, t), check scenes through the working-distance homography, as the summary
measures them. Where the pairs come from: ``calibration.errors.json``'s evidence (``rgbt.sidecar``);
without it the calibration's sample pair only.
"""

from __future__ import annotations

import base64
import html
import math
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt.calibration import RigCalibration, load_calibration
from rgbt.io import ImageReadError, read_image
from rgbt.report import plane_homography, report_warnings, undistort_thermal, warp_rgb_to_thermal
from rgbt.report_plots import outlier_views, plot_by_distance, plot_coverage, plot_per_view
from rgbt.sidecar import with_full_errors
from rgbt.utils import atomic_write_text, to_uint8

__all__ = ["overlay_pairs", "render_html_report", "write_html_report"]

_PLOT_TITLES = {
    "errors_scatter.png": "Registration error x vs y, every point",
    "errors_by_distance.png": "Registration error per pair vs distance",
    "per_view_rms.png": "Reprojection RMS per view",
    "coverage.png": "Board coverage per camera",
    "overlay.png": "Sample pair overlay",
}
_ROWS = (("homography", "homography (extrinsics, working distance)"),
         ("homography_paper", "homography_paper (paper eq. 18)"),
         ("board_plane", "extrinsics, each board's own plane"))


def _esc(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _jpeg(img: np.ndarray, quality: int = 90) -> str:
    bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return _data_uri(buf.tobytes(), "image/jpeg")


# ------------------------------------------------------------------------------------------ overlays
def overlay_pairs(calib: RigCalibration) -> list[dict[str, Any]]:
    """The pairs the page overlays: every held-out board pair and check scene in the sidecar's evidence
    (``name``, ``kind``, ``rgb``, ``thermal``, ``H`` and ``how``), else the calibration's sample pair."""
    err = calib.errors or {}
    ev = calib.extra.get("evidence") or {}
    d_w = calib.homography.distance_m if calib.homography is not None else None
    default_how = f"working-distance homography H({'infinity' if d_w is None else f'{d_w:g} m'})"
    out: list[dict[str, Any]] = []
    held = ((err.get("holdout") or {}).get("heldout_pairs")) or []
    for name in held:
        rec = (ev.get("pairs") or {}).get(name)
        if not rec or not rec.get("rgb") or not rec.get("thermal"):
            continue
        H, how = None, default_how
        if rec.get("plane_normal") is not None and calib.extrinsics is not None:
            H = plane_homography(calib, np.asarray(rec["plane_normal"]), float(rec["plane_distance_m"]))
            how = f"this board's own plane ({float(rec['distance_m']):.2f} m, from R, t)"
        out.append({"name": name, "kind": "held-out board", "rgb": rec["rgb"], "thermal": rec["thermal"], "H": H,
                    "how": how, "key": "board_plane" if H is not None else "homography", "section": "registration"})
    for name, rec in (ev.get("checks") or {}).items():
        if rec.get("rgb") and rec.get("thermal"):
            dist = rec.get("distance_m")
            kind = f"check scene, {dist:.1f} m" if isinstance(dist, (int, float)) else "check scene"
            out.append({"name": name, "kind": kind, "rgb": rec["rgb"], "thermal": rec["thermal"], "H": None,
                        "how": default_how, "key": "homography", "section": "checks"})
    if not out:
        sample = calib.extra.get("sample_pair") or {}
        if sample.get("rgb") and sample.get("thermal"):
            H, how = None, default_how
            if sample.get("plane_normal") is not None and calib.extrinsics is not None:
                H = plane_homography(calib, np.asarray(sample["plane_normal"]), float(sample["plane_distance_m"]))
                how = f"this board's own plane ({float(sample['plane_distance_m']):.2f} m, from R, t)"
            section = "checks" if sample.get("kind") == "check" else "registration"
            out.append({"name": sample.get("name", "sample"), "kind": f"sample pair ({sample.get('kind', '?')})",
                        "rgb": sample["rgb"], "thermal": sample["thermal"], "H": H, "how": how,
                        "key": "homography" if H is None else "board_plane", "section": section})
    return out


def _pair_rms(calib: RigCalibration, pair: dict[str, Any]) -> float | None:
    err = calib.errors or {}
    sec = (err.get(pair["section"]) or {}).get(pair["key"]) or {}
    for p in sec.get("per_pair") or []:
        if p.get("pair") == pair["name"] and p.get("rms") is not None:
            return float(p["rms"])
    return None


def _overlay_html(calib: RigCalibration, pair: dict[str, Any], i: int) -> str:
    """One viewer: the thermal image (false colour) under the warped RGB, slider, mode and zoom controls."""
    try:
        rgb = read_image(pair["rgb"], color=True)
        th = read_image(pair["thermal"])
    except ImageReadError as e:
        return f'<p class="note">{_esc(pair["name"])}: overlay skipped ({_esc(e)})</p>'
    warped = warp_rgb_to_thermal(calib, rgb, H=pair["H"])
    th_u = undistort_thermal(calib, th)
    t8 = th_u if th_u.dtype == np.uint8 else to_uint8(th_u, 1, 99)
    if t8.ndim == 3:
        t8 = cv2.cvtColor(t8, cv2.COLOR_RGB2GRAY)
    t_col = cv2.cvtColor(cv2.applyColorMap(t8, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
    w8 = warped if warped.dtype == np.uint8 else to_uint8(warped, 1, 99)
    rms = _pair_rms(calib, pair)
    h, w = t8.shape[:2]
    rms_txt = f", {rms:.2f} px RMS on its points" if rms is not None else ""
    return f"""<section class="pair" id="pair-{i}">
<h3>{_esc(pair['name'])} <small>{_esc(pair['kind'])}: RGB warped through {_esc(pair['how'])}{_esc(rms_txt)}</small></h3>
<div class="controls">
<label>mode <select class="mode"><option value="swipe">swipe</option><option value="blend">blend</option>
</select></label>
<label>RGB <input class="mix" type="range" min="0" max="100" value="50" aria-label="swipe or blend amount"></label>
<button class="zin" type="button">zoom +</button><button class="zout" type="button">zoom &minus;</button>
<button class="zreset" type="button">1:1</button><span class="zlabel">100%</span>
</div>
<div class="stage" style="width:{w}px;height:{h}px"><div class="wrap" style="width:{w}px;height:{h}px">
<img class="base" alt="thermal {_esc(pair['name'])}" width="{w}" height="{h}" src="{_jpeg(t_col)}">
<img class="top" alt="RGB warped {_esc(pair['name'])}" width="{w}" height="{h}" src="{_jpeg(w8)}">
<div class="line"></div></div></div>
<p class="note">{_esc(Path(pair['rgb']).name)} over {_esc(Path(pair['thermal']).name)} in the undistorted thermal
frame. Swipe: RGB left of the line, thermal right of it; blend: RGB opacity. Edges must run on across the line.</p>
</section>"""


# ------------------------------------------------------------------------------------------ tables
def _summary_table(calib: RigCalibration) -> str:
    err = calib.errors or {}
    rows = []
    for section, scenes in (("registration", f"boards ({err.get('evaluated_on', 'pairs')})"),
                            ("checks", f"{len((err.get('checks') or {}).get('pairs') or [])} check scene(s)")):
        sec = err.get(section) or {}
        for key, label in _ROWS:
            o = (sec.get(key) or {}).get("overall") or {}
            if o.get("n_points"):
                rows.append(f"<tr><td>{_esc(scenes)}</td><td>{_esc(label)}</td><td>{o['n_points']}</td>"
                            f"<td>{o['rms_x']:.3f}</td><td>{o['rms_y']:.3f}</td><td><b>{o['rms']:.3f}</b></td>"
                            f"<td>{o['max']:.3f}</td></tr>")
    if not rows:
        return '<p class="note">no registration errors recorded</p>'
    return ("<table><tr><th>scenes</th><th>homography</th><th>points</th><th>rms x</th><th>rms y</th><th>rms</th>"
            "<th>max</th></tr>" + "".join(rows) + "</table>")


def _camera_table(calib: RigCalibration) -> str:
    rows = []
    for name, label in (("rgb", "RGB"), ("thermal", "thermal")):
        cam = getattr(calib, name)
        K, ex = cam.K, cam.extra or {}

        def val(v: float, key: str, ex: dict[str, Any] = ex) -> str:
            s = ex.get(key)
            return f"{v:.3f}" + (f" &plusmn; {s:.3f}" if isinstance(s, (int, float)) else "")

        dist = " ".join(f"{v:+.5f}" for v in cam.dist_coeffs)
        out = ", ".join(f"{_esc(v)} ({r:.3f} px, {ratio:.1f}x median)" for v, r, ratio in outlier_views(calib, name))
        rms = f"{cam.rms_px:.3f}" if cam.rms_px is not None else "n/a"
        rows.append(f"<tr><td>{label}</td><td>{_esc(cam.model)}</td><td>{cam.image_size[0]}x{cam.image_size[1]}</td>"
                    f"<td>{val(K[0, 0], 'std_fx')}</td><td>{val(K[1, 1], 'std_fy')}</td>"
                    f"<td>{val(K[0, 2], 'std_cx')}</td><td>{val(K[1, 2], 'std_cy')}</td><td><code>{dist}</code></td>"
                    f"<td>{rms}</td><td>{cam.views_used if cam.views_used is not None else ''}</td>"
                    f"<td>{out or 'none'}</td></tr>")
    return ("<table><tr><th>camera</th><th>model</th><th>size</th><th>fx</th><th>fy</th><th>cx</th><th>cy</th>"
            "<th>distortion (OpenCV order)</th><th>RMS px</th><th>views</th><th>outlier views (&gt; 3x median)</th>"
            "</tr>" + "".join(rows) + "</table>")


def _rig_line(calib: RigCalibration) -> str:
    e = calib.extrinsics
    if e is None:
        return '<p class="note">no extrinsics (R, t) in this calibration</p>'
    ang = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(e.R) - 1) / 2))))
    method = ((calib.errors or {}).get("extrinsics") or {}).get("method", "?")
    bd = (calib.errors or {}).get("board_distance_m") or {}
    dist = f"; boards {bd['min']:.2f}&ndash;{bd['max']:.2f} m (median {bd['median']:.2f} m)" if bd else ""
    d_w = calib.homography.distance_m if calib.homography is not None else None
    return (f"<p>baseline <b>{e.baseline_m * 1000:.1f} mm</b>, rotation {ang:.3f}&deg;, t = "
            f"[{', '.join(f'{v * 1000:.1f}' for v in e.t_m)}] mm ({_esc(method)}){dist}; working distance "
            f"{'infinity' if d_w is None else f'{d_w:g} m'}</p>")


def _warnings_html(calib: RigCalibration) -> str:
    items = report_warnings(calib)  # outlier views included (rgbt.report_plots.outlier_views)
    if not items:
        return '<p class="ok">No warnings: nothing about this calibration stands out.</p>'
    return "<ul class=\"warnings\">" + "".join(f"<li>{_esc(w)}</li>" for w in items) + "</ul>"


def _plot_images(calib: RigCalibration, plots: Sequence[Path] | None) -> list[tuple[str, bytes]]:
    """(file name, PNG bytes) of the given plots, or of the distance, per-view and coverage plots drawn now."""
    if plots is not None:
        return [(Path(p).name, Path(p).read_bytes()) for p in plots
                if Path(p).suffix.lower() == ".png" and Path(p).is_file()]
    with tempfile.TemporaryDirectory(prefix="rgbt-report-") as tmp:
        drawn = [fn(calib, Path(tmp) / name) for fn, name in ((plot_by_distance, "errors_by_distance.png"),
                                                               (plot_per_view, "per_view_rms.png"),
                                                               (plot_coverage, "coverage.png"))]
        return [(p.name, p.read_bytes()) for p in drawn if p is not None]


_CSS = """body{font:14px/1.45 system-ui,sans-serif;margin:1.5em auto;max-width:1400px;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ddd}h3 small{color:#666;font-weight:400}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}
td:first-child,th:first-child,td:nth-child(2){text-align:left}.warnings li{margin:.3em 0}.note{color:#555}
.ok{color:#161}.plot img{max-width:100%;border:1px solid #ddd}.stage{overflow:hidden;position:relative;
border:1px solid #888;cursor:grab;max-width:100%;background:#000}.wrap{position:absolute;left:0;top:0;
transform-origin:0 0}.wrap img{position:absolute;left:0;top:0;image-rendering:pixelated;user-select:none;
-webkit-user-drag:none}.line{position:absolute;top:0;bottom:0;width:0;border-left:1px solid #fff;
box-shadow:0 0 2px #000;pointer-events:none}.controls{margin:.4em 0}.controls>*{margin-right:.8em}"""

_JS = """(function(){
function viewer(sec){
  var top=sec.querySelector('img.top'),wrap=sec.querySelector('.wrap'),stage=sec.querySelector('.stage'),
      mix=sec.querySelector('.mix'),mode=sec.querySelector('.mode'),zl=sec.querySelector('.zlabel'),
      line=sec.querySelector('.line');
  var z=1,tx=0,ty=0,drag=null;
  function paint(){
    var v=Number(mix.value);
    if(mode.value==='swipe'){top.style.opacity=1;top.style.clipPath='inset(0 '+(100-v)+'% 0 0)';
      line.style.display='block';line.style.left=v+'%';}
    else{top.style.clipPath='none';top.style.opacity=v/100;line.style.display='none';}
    wrap.style.transform='translate('+tx+'px,'+ty+'px) scale('+z+')';zl.textContent=Math.round(z*100)+'%';
  }
  function zoom(f,cx,cy){
    var nz=Math.min(16,Math.max(1,z*f));
    if(cx===undefined){cx=stage.clientWidth/2;cy=stage.clientHeight/2;}
    tx=cx-(cx-tx)*nz/z;ty=cy-(cy-ty)*nz/z;z=nz;clamp();paint();
  }
  function clamp(){
    var w=stage.clientWidth,h=stage.clientHeight;
    tx=Math.min(0,Math.max(w-w*z,tx));ty=Math.min(0,Math.max(h-h*z,ty));
  }
  mix.addEventListener('input',paint);mode.addEventListener('change',paint);
  sec.querySelector('.zin').addEventListener('click',function(){zoom(2);});
  sec.querySelector('.zout').addEventListener('click',function(){zoom(0.5);});
  sec.querySelector('.zreset').addEventListener('click',function(){z=1;tx=0;ty=0;paint();});
  stage.addEventListener('wheel',function(e){e.preventDefault();var r=stage.getBoundingClientRect();
    zoom(e.deltaY<0?1.25:0.8,e.clientX-r.left,e.clientY-r.top);},{passive:false});
  stage.addEventListener('mousedown',function(e){drag=[e.clientX-tx,e.clientY-ty];e.preventDefault();});
  window.addEventListener('mouseup',function(){drag=null;});
  window.addEventListener('mousemove',function(e){if(drag){tx=e.clientX-drag[0];ty=e.clientY-drag[1];
    clamp();paint();}});
  paint();
}
document.querySelectorAll('section.pair').forEach(viewer);
})();"""


def render_html_report(calibration: str | Path | RigCalibration, *, plots: Sequence[Path] | None = None,
                       max_overlays: int = 12) -> str:
    """The report page as one HTML string (see the module docstring).

    Args:
        calibration: a calibration file (its sidecar is read when it belongs to it) or a ``RigCalibration``.
        plots: PNG files to embed (``rgbt.report.write_report``'s); None draws the distance, per-view and
            coverage plots.
        max_overlays: at most this many interactive overlays (held-out pairs first, then check scenes).
    """
    calib = with_full_errors(load_calibration(calibration))
    pairs = overlay_pairs(calib)
    overlays = "\n".join(_overlay_html(calib, p, i) for i, p in enumerate(pairs[:max_overlays]))
    if len(pairs) > max_overlays:
        overlays += f'<p class="note">{len(pairs) - max_overlays} more pair(s) not shown</p>'
    figs = "\n".join(
        f'<figure class="plot"><figcaption>{_esc(_PLOT_TITLES.get(name, name))}</figcaption>'
        f'<img alt="{_esc(name)}" src="{_data_uri(data, "image/png")}"></figure>'
        for name, data in _plot_images(calib, plots))
    title = f"rgbt calibration report: {calib.source or 'calibration'}"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{_esc(title)}</title>
<link rel="icon" href="data:,"><meta name="viewport" content="width=device-width, initial-scale=1">
<style>{_CSS}</style></head><body>
<h1>{_esc(title)}</h1>
<p class="note">inputs hash {_esc(calib.inputs_hash or 'n/a')}; rgbt {_esc((calib.versions or {}).get('rgbt', '?'))}.
Judge the rig by the row <i>each board's own plane</i> (R, t on held-out boards) and by the check scenes through the
working-distance homography: both should be well under 1 px. The board rows of the working-distance homography
include the parallax between the board's distance and the working distance.</p>
<h2>Summary: registration error (thermal px)</h2>{_summary_table(calib)}
<h2>Rig</h2>{_rig_line(calib)}
<h2>Cameras</h2>{_camera_table(calib)}
<h2>Warnings</h2>{_warnings_html(calib)}
<h2>Overlays: RGB warped onto thermal</h2>{overlays or '<p class="note">no pair images found</p>'}
<h2>Plots</h2>{figs or '<p class="note">no plots</p>'}
<script>{_JS}</script>
</body></html>
"""


def write_html_report(calibration: str | Path | RigCalibration, path: str | Path, *,
                      plots: Sequence[Path] | None = None, max_overlays: int = 12) -> Path:
    """Write :func:`render_html_report` to ``path`` (atomically); returns the path."""
    return atomic_write_text(path, render_html_report(calibration, plots=plots, max_overlays=max_overlays))
