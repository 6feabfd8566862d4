"""The run report: one static HTML page for a whole workdir.

At the top the funnel (clips in; per stage in DAG order how many entered, passed, were rejected and
failed, and the rejections grouped by reason code, or by the reason text with its numbers blanked where a
stage writes no code), the evaluation against ground truth when there is one, and an index of every
clip. Then one section per clip, accepted or not: frame thumbnails, where it stopped and why, every
stage's row, the camera path from above and from the side, the middle frame's depth and valid mask,
the quality features and the classifier's votes, and its scores against ground truth. Clips with
quality features carry good / bad buttons that fill a ``clip_id,label`` box, to copy or download as
``labels.csv`` for ``annotate classifier train``.

Images are PNG files in ``<page stem>_files/`` beside the page, referenced by relative paths.
"""

from __future__ import annotations

import html
import math
import re
import shutil
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from annotate.visual.clips import ClipView
from annotate.visual.figures import depth_bgr, mask_gray, thumb, trajectory_svg, write_png

#: Per-model probability columns of the quality stage, in the order shown.
VOTE_COLUMNS = (("XGBoost", "score_xgboost"), ("random forest", "score_random_forest"), ("CatBoost", "score_catboost"))
#: Metric columns shown per clip: (label, ClipMetrics field, format).
METRICS = (
    ("AUC@3", "auc3", "{:.1f}"),
    ("AUC@30", "auc30", "{:.1f}"),
    ("RRA@5", "rra5", "{:.1f}"),
    ("RTA@5", "rta5", "{:.1f}"),
    ("focal err %", "focal_error_pct", "{:.2f}"),
    ("registered", "registered_fraction", "{:.0%}"),
    ("δ<1.25", "delta125", "{:.1f}"),
    ("AbsRel", "absrel", "{:.3f}"),
    ("valid px", "valid_fraction", "{:.0%}"),
)
_NUMBER = re.compile(r"[-+]?\d+(?:[.,]\d+)*(?:e[-+]?\d+)?%?", re.IGNORECASE)


@dataclass(frozen=True)
class StageFunnel:
    """One stage's counts over the clips that reached it; ``reasons``: (key, count), most common first."""

    stage: str
    entered: int
    ok: int
    rejected: int
    failed: int
    reasons: list[tuple[str, int]]


@dataclass
class Evaluation:
    """Scores against ground truth: ``metrics`` {clip_id: ClipMetrics}; ``cloud_within`` {clip_id: share
    of fused points within ``cloud_tolerance`` of the GT scale of the GT surface}; ``gt_root``."""

    gt_root: Path
    metrics: dict[str, Any] = field(default_factory=dict)
    cloud_within: dict[str, float] = field(default_factory=dict)
    cloud_tolerance: float = 0.01


def reason_key(row: Mapping[str, Any]) -> str:
    """How a non-ok row is grouped: its ``reason_code`` when the stage writes one, else ``error_type`` for
    a failure, else its reason with the numbers blanked (``#``), cut at 90 characters."""
    if row.get("reason_code"):
        return str(row["reason_code"])
    if row["status"] == "failed":
        return f"failed: {row.get('error_type') or 'error'}"
    text = _NUMBER.sub("#", row.get("reason") or "no reason given")
    return text if len(text) <= 90 else text[:89] + "…"


def funnel(clips: Sequence[ClipView], order: Sequence[str]) -> list[StageFunnel]:
    """Per stage (in ``order``) the counts over the clips that have a row of it."""
    out = []
    for stage in order:
        rows = [c.rows[stage] for c in clips if stage in c.rows]
        if not rows:
            continue
        status = Counter(r["status"] for r in rows)
        reasons = Counter(reason_key(r) for r in rows if r["status"] != "ok")
        out.append(StageFunnel(stage, len(rows), status["ok"], status["rejected"], status["failed"],
                               reasons.most_common()))  # fmt: skip
    return out


def _fmt(v: Any, spec: str = "{:.4g}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float | int | np.floating | np.integer):
        return spec.format(v)
    return html.escape(str(v))


def _anchor(clip: ClipView) -> str:
    return "clip-" + re.sub(r"[^A-Za-z0-9_-]", "_", clip.name)


def _verdict(clip: ClipView) -> str:
    if clip.accepted:
        return '<span class="badge ok">accepted</span>'
    code = f" <code>{html.escape(clip.reason_code)}</code>" if clip.reason_code else ""
    status = clip.rows.get(clip.outcome.stage, {}).get("status", "rejected")
    return (
        f'<span class="badge {html.escape(status)}">{html.escape(status)} at {html.escape(clip.outcome.stage)}</span>'
        f"{code} {html.escape(clip.outcome.reason or '')}"
    )


_CSS = """body{font-family:system-ui,sans-serif;margin:1em 2em;color:#222}h1{margin-bottom:0}
section.clip{border-top:2px solid #888;padding:.5em 0}img{margin:2px;border:1px solid #ccc;vertical-align:top}
table{border-collapse:collapse;font-size:12px;margin:.3em 0}td,th{padding:1px 6px;border-bottom:1px solid #eee;
text-align:left;vertical-align:top}.row{display:flex;gap:1em;align-items:flex-start;flex-wrap:wrap}
.badge{padding:1px 6px;border-radius:3px;color:#fff;font-size:12px}.ok{background:#2a7}.rejected{background:#c63}
.failed{background:#b22}.index{display:flex;flex-wrap:wrap;gap:6px}.card{width:168px;font-size:11px;
border:1px solid #ddd;padding:3px}.card a{color:#222;text-decoration:none}.bar{display:inline-block;height:10px;
background:#36c;vertical-align:middle}.muted{color:#777}textarea{width:40em;height:8em}code{font-size:11px;overflow-wrap:anywhere}"""

_SCRIPT = """<script>
function labelRows(){const rows=["clip_id,label"];
document.querySelectorAll("input.label:checked").forEach(r=>rows.push(r.name+","+r.value));return rows.join("\\n");}
function setLabel(){document.getElementById("labels").value=labelRows();}
document.querySelectorAll("input.label").forEach(r=>r.addEventListener("change",setLabel));
document.getElementById("download").addEventListener("click",()=>{
const a=document.createElement("a");a.href=URL.createObjectURL(new Blob([labelRows()+"\\n"],{type:"text/csv"}));
a.download="labels.csv";document.body.appendChild(a);a.click();a.remove();});
</script>"""


class _Images:
    """Writes the page's PNG files into its ``<stem>_files/`` folder and returns their relative paths."""

    def __init__(self, out_html: Path) -> None:
        self.dir = out_html.parent / f"{out_html.stem}_files"
        shutil.rmtree(self.dir, ignore_errors=True)
        self.dir.mkdir(parents=True)

    def img(self, name: str, image: np.ndarray, alt: str, rgb: bool = False) -> str:
        write_png(self.dir / name, image, rgb=rgb)
        return f'<img src="{self.dir.name}/{name}" alt="{html.escape(alt)}">'


def _funnel_html(clips: Sequence[ClipView], stages: list[StageFunnel]) -> str:
    n = len(clips)
    accepted = sum(c.accepted for c in clips)
    width = 240 / max(n, 1)
    parts = ["<h2>Funnel</h2>", "<table><tr><th>stage</th><th>entered</th><th></th><th>ok</th><th>rejected</th>"
             "<th>failed</th><th>rejected / failed by reason</th></tr>"]  # fmt: skip
    parts.append(f'<tr><td>clips in</td><td>{n}</td><td><span class="bar" style="width:{n * width:.0f}px"></span>'
                 "</td><td></td><td></td><td></td><td></td></tr>")  # fmt: skip
    for s in stages:
        why = "<br>".join(f"{k} <b>×{c}</b>" for k, c in ((html.escape(k), c) for k, c in s.reasons))
        parts.append(
            f"<tr><td>{html.escape(s.stage)}</td><td>{s.entered}</td>"
            f'<td><span class="bar" style="width:{s.ok * width:.0f}px"></span></td>'
            f"<td>{s.ok}</td><td>{s.rejected}</td><td>{s.failed}</td><td>{why}</td></tr>"
        )
    parts.append(f"<tr><th>accepted</th><th>{accepted}</th><td><span class='bar' style='width:{accepted * width:.0f}px;"
                 f"background:#2a7'></span></td><td colspan=4>yield {accepted / max(n, 1):.0%}</td></tr></table>")  # fmt: skip
    return "".join(parts)


def _eval_html(clips: Sequence[ClipView], ev: Evaluation) -> str:
    scored = [c for c in clips if c.clip_id in ev.metrics and ev.metrics[c.clip_id].auc30 is not None]
    head = "".join(f"<th>{html.escape(label)}</th>" for label, _, _ in METRICS)
    tol = f"fused within {ev.cloud_tolerance:.0%}"
    parts = [f"<h2>Against ground truth</h2><p class='muted'>GT scenes from <code>{html.escape(str(ev.gt_root))}</code>"
             f"; {len(scored)} of {len(clips)} clips scored (as <code>annotate eval --workdir</code>). {tol}: share of "
             "fused.ply points within that share of the median GT depth of the GT surface.</p>",
             f"<table><tr><th>clip</th><th>verdict</th>{head}<th>{tol}</th></tr>"]  # fmt: skip
    for c in scored:
        m = ev.metrics[c.clip_id]
        cells = "".join(f"<td>{_fmt(getattr(m, key), spec)}</td>" for _, key, spec in METRICS)
        cloud = _fmt(ev.cloud_within.get(c.clip_id), "{:.1%}")
        verdict = "accepted" if c.accepted else f"stopped at {c.outcome.stage}"
        parts.append(f'<tr><td><a href="#{_anchor(c)}">{html.escape(c.name)}</a></td><td>{verdict}</td>{cells}'
                     f"<td>{cloud}</td></tr>")  # fmt: skip
    parts.append("</table>")
    return "".join(parts)


def _card_html(ci: int, c: ClipView, images: _Images, width: int) -> str:
    """The clip's card in the index: its middle frame, name, and where it stopped."""
    pic = ""
    if c.frames:
        pic = images.img(f"c{ci}_index.png", thumb(c.frames[len(c.frames) // 2], width), c.name, rgb=True)
    if c.accepted:
        badge = '<span class="badge ok">accepted</span>'
    else:
        status = html.escape(c.rows.get(c.outcome.stage, {}).get("status", "rejected"))
        badge = f'<span class="badge {status}">{html.escape(c.outcome.stage)}</span>'
    code = f"<br><code>{html.escape(c.reason_code)}</code>" if c.reason_code else ""
    return f'<div class="card"><a href="#{_anchor(c)}">{pic}<br><b>{html.escape(c.name)}</b></a> {badge}{code}</div>'


def _rows_table(clip: ClipView) -> str:
    rows = []
    for stage, r in clip.rows.items():
        why = r.get("reason") or (f"{r.get('error_type')}: {r.get('error')}" if r["status"] == "failed" else "")
        code = r.get("reason_code") or ""
        rows.append(f"<tr><td>{html.escape(stage)}</td><td class='{html.escape(r['status'])}-text'>{r['status']}</td>"
                    f"<td><code>{html.escape(code)}</code></td><td>{html.escape(why or '')}</td>"
                    f"<td>{_fmt(r.get('seconds'), '{:.1f} s')}</td></tr>")  # fmt: skip
    return (
        "<table><tr><th>stage</th><th>status</th><th>code</th><th>reason</th><th>time</th></tr>"
        + "".join(rows)
        + "</table>"
    )


def _quality_html(row: Mapping[str, Any] | None, feature_names: Sequence[str]) -> str:
    if not row:
        return ""
    votes = "".join(f"<tr><td>{name}</td><td>{_fmt(row.get(col), '{:.3f}')}</td></tr>" for name, col in VOTE_COLUMNS)
    verdict = (
        f"<tr><td>classifier</td><td>{_fmt(row.get('classifier'))}</td></tr>"
        f"<tr><td>ensemble score</td><td>{_fmt(row.get('score'), '{:.3f}')}</td></tr>{votes}"
        f"<tr><td>accept</td><td>{_fmt(row.get('accept'))}</td></tr>"
        f"<tr><td>failed rules</td><td>{_fmt(row.get('failed_rules'))}</td></tr>"
    )
    feats = "".join(f"<tr><td>{html.escape(n)}</td><td>{_fmt(row.get(n))}</td></tr>" for n in feature_names)
    return (f"<table><tr><th colspan=2>classifier votes</th></tr>{verdict}</table>"
            f"<table><tr><th colspan=2>quality features</th></tr>{feats}</table>")  # fmt: skip


def _clip_html(ci: int, clip: ClipView, images: _Images, ev: Evaluation | None, n_thumbs: int, width: int,
               feature_names: Sequence[str]) -> str:  # fmt: skip
    o = clip.outcome
    parts = [f'<section class="clip" id="{_anchor(clip)}"><h2>{html.escape(clip.name)} '
             f'<small class="muted">{html.escape(o.source)} · {html.escape(clip.clip_id)}</small></h2>'
             f"<p>{_verdict(clip)}</p>"]  # fmt: skip
    if "quality" in clip.rows:
        cid = html.escape(clip.clip_id)
        parts.append(f'<p>label: <label><input class="label" type="radio" name="{cid}" value="1"> good</label> '
                     f'<label><input class="label" type="radio" name="{cid}" value="0"> bad</label></p>')  # fmt: skip
    n = len(clip.frames)
    pick = sorted(set(np.linspace(0, n - 1, min(n, n_thumbs)).round().astype(int).tolist())) if n else []
    thumbs = [images.img(f"c{ci}_f{i:05d}.png", thumb(clip.frames[i], width), f"frame {clip.frame_names[i]}", rgb=True)
              for i in pick]  # fmt: skip
    parts.append(f"<div>{''.join(thumbs)}</div>")
    previews = []
    scene = clip.scene
    if scene is not None and len(scene) > 0:
        previews += [trajectory_svg(scene.cam_from_worlds, "top"), trajectory_svg(scene.cam_from_worlds, "side")]
        mid = len(scene) // 2
        if scene.depths is not None:
            previews.append(images.img(f"c{ci}_depth.png", thumb(depth_bgr(scene.depths[mid]), width),
                                       f"depth, frame {scene.image_names[mid]}"))  # fmt: skip
        if scene.masks is not None:
            previews.append(images.img(f"c{ci}_mask.png", thumb(mask_gray(scene.masks[mid]), width),
                                       f"valid mask, frame {scene.image_names[mid]}"))  # fmt: skip
        facts = (f"geometry from {html.escape(clip.scene_stage or '?')}: {len(scene)} frames"
                 f"{'' if clip.sparse_xyz is None else f', {len(clip.sparse_xyz)} sparse points'}"
                 f"{'' if clip.fused_xyz is None else f', {len(clip.fused_xyz)} fused points'}")  # fmt: skip
        parts.append(f"<p class='muted'>{facts}</p>")
    parts.append(f'<div class="row">{"".join(previews)}</div>')
    tables = [_rows_table(clip), _quality_html(clip.rows.get("quality"), feature_names)]
    if ev is not None and clip.clip_id in ev.metrics:
        m = ev.metrics[clip.clip_id]
        cells = "".join(
            f"<tr><td>{label}</td><td>{_fmt(getattr(m, key), spec)}</td></tr>" for label, key, spec in METRICS
        )
        if clip.clip_id in ev.cloud_within:
            cells += (
                f"<tr><td>fused within {ev.cloud_tolerance:.0%}</td><td>{ev.cloud_within[clip.clip_id]:.1%}</td></tr>"
            )
        tables.append(f"<table><tr><th colspan=2>against GT</th></tr>{cells}</table>")
    parts.append(f'<div class="row">{"".join(tables)}</div></section>')
    return "".join(parts)


def render_report(
    clips: Iterable[ClipView],
    out_html: str | Path,
    *,
    title: str,
    order: Sequence[str],
    feature_names: Sequence[str] = (),
    evaluation: Evaluation | None = None,
    n_thumbs: int = 6,
    width: int = 160,
) -> tuple[Path, int]:
    """Write the page (``title`` in its heading; ``order``: the stages in DAG order) and its image folder
    (replaced if present); returns the page's path and how many clips it shows. Each clip is drawn as
    it comes and then released (:meth:`ClipView.release`), so ``clips`` may be a lazy iterable; the
    scores in ``evaluation`` are read once every clip is drawn."""
    out = Path(out_html)
    out.parent.mkdir(parents=True, exist_ok=True)
    images = _Images(out)
    seen: list[ClipView] = []
    sections, cards = [], []
    for ci, clip in enumerate(clips):
        cards.append(_card_html(ci, clip, images, width))
        sections.append(_clip_html(ci, clip, images, evaluation, n_thumbs, width, feature_names))
        clip.release()
        seen.append(clip)
    body = [f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]  # fmt: skip
    body.append(_funnel_html(seen, funnel(seen, order)))
    if evaluation is not None:
        body.append(_eval_html(seen, evaluation))
    body.append("<h2>Clips</h2><div class='index'>" + "".join(cards) + "</div>")
    body.extend(sections)
    body.append('<h2>Labels</h2><p>Clips with quality features have good / bad buttons; the box collects '
                '<code>clip_id,label</code> lines for <code>annotate classifier train</code>.</p>'
                '<textarea id="labels" readonly>clip_id,label</textarea><br>'
                '<button id="download" type="button">download labels.csv</button>')  # fmt: skip
    body.append(_SCRIPT + "</body></html>\n")
    out.write_text("\n".join(body), encoding="utf-8")
    return out, len(seen)
