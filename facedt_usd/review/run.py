"""The whole review of a run, written into ``OUTDIR/review/``.

:func:`write_run_review` (after a run): per face the EXR and the landmark PNGs (labelled, and
plain for the page's switch), the contact sheet, per target and shape the shape image, and the
page ``index.html``. :func:`write_failure_review` (when the landmark stage refused a face):
the failure image of the best view and a page that shows it with the error.

Files (names are the faces' review names, see :func:`facedt_usd.pipeline.review_names`)::

    review/index.html                the page (open it from the file browser)
    review/<face>.exr                multi-part EXR (docs/review.md)
    review/<face>.png                landmarks: overlay, index labels, title, legend
    review/<face>_points.png         the same without labels, title or legend
    review/<face>_failed.png         the refused face's best view (failures only)
    review/contact_sheet.png         every face's overlay, one title each, one legend
    review/shapes/<target>/NNN_<shape>.png
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from facedt_usd.errors import LandmarkError
from facedt_usd.review.exr import write_face_review
from facedt_usd.review.page import write_page
from facedt_usd.review.shape_images import safe_name, write_shape_images
from facedt_usd.review.thumbnail import write_contact_sheet, write_failure_image

__all__ = ["write_run_review", "write_failure_review", "authored_disagreement"]

log = logging.getLogger(__name__)


def _noop(stage, done, total, message=""):
    pass


def authored_disagreement(result, detector, min_confidence: float, tolerance: float):
    """Authored points the detector places elsewhere on the same render.

    result : LandmarkResult of authored ids (view ``override``); detector : Detector.
    tolerance : distance, as a fraction of the detected outer-eye-corner distance (36-45).
    Returns ((68,) bool, (68, 2) detected pixels, confidence), or None when the detector finds
    no face it trusts (below ``min_confidence``) on the render.
    """
    r = result.raster
    try:
        det = detector.detect(r.image, r.valid)
    except LandmarkError as exc:
        log.info("authored landmarks not compared: %s", exc)
        return None
    conf = float(det.confidence)
    pts = np.asarray(det.points, dtype=np.float64).reshape(-1, 2)
    if conf < min_confidence or pts.shape != (68, 2) or not np.isfinite(pts).all():
        return None
    vp = getattr(result, "vertex_pixels", None)
    auth = np.asarray(vp if vp is not None else result.detected, dtype=np.float64)
    eye = float(np.linalg.norm(pts[36] - pts[45]))
    dist = np.linalg.norm(auth - pts, axis=1)
    ok = np.asarray(result.used, bool) & np.isfinite(dist)
    dis = ok & (dist > tolerance * max(eye, 1.0))
    return dis, pts, conf


def _face_entry(prim: str, info: dict, image: str | None, plain: str | None) -> dict:
    facts = []
    for key in ("view", "confidence", "points", "triangles", "override"):
        if key in info:
            v = info[key]
            facts.append((key, f"{v:.3f}" if isinstance(v, float) else v))
    corr = info.get("correction") or {}
    if corr:
        facts.append(("correction", "; ".join(f"{k}: {v}" for k, v in sorted(corr.items()))))
    if info.get("authored_disagree"):
        facts.append(("authored points off the detection", info["authored_disagree"]))
    return {"prim": prim, "role": info.get("role"), "image": image, "image_plain": plain,
            "facts": facts}


def _seal_text(seal: dict) -> str:
    """One line for a seal pair of the report (``targets[t]["seals"]``, see
    :func:`facedt_usd.transfer.seal.seal_checks`); missing figures read "-"."""
    def mm(key):
        v = seal.get(key)
        return f"{v:.2f} mm" if isinstance(v, (int, float)) else "-"

    left = f", {mm('gap_mm')} apart (closed lips {mm('closed_gap_mm')}, rest " \
        f"{mm('rest_gap_mm')})" if "gap_mm" in seal else ""
    return (f"{seal.get('opening', '?')} + {seal.get('closing', '?')} ({seal.get('mode', '-')}"
            f"): lips {mm('gap_change_mm')} from rest{left}, crossing {mm('crossing_mm')} "
            f"(source {mm('source_gap_change_mm')}, {mm('source_crossing_mm')}), "
            f"{seal.get('status', '-')}")


def _pieces_text(pieces: list) -> str:
    """One line for how a target's pieces move (``targets[t]["pieces"]``): per prim (or face
    subset, on a mesh split by material subsets) and rule, with how each was matched
    (``rigid (group of 16)``, ``follow_skin (hair)``) and a count where one prim holds several
    alike."""
    seen: dict = {}
    for p in pieces or []:
        group = p.get("source_group") or []
        leaf = "skin" if p.get("piece") == "skin" else (
            p.get("subset") or str(p.get("prim") or "?").rsplit("/", 1)[-1])
        key = (leaf, p.get("rule"), p.get("matched_by"), len(group))
        seen[key] = seen.get(key, 0) + 1
    out = []
    for (prim, rule, how, group), n in seen.items():
        text = f"{prim}: {rule}"
        if how:
            text += f" ({how}{f' of {group}' if group else ''})"
        out.append(text + (f" \u00d7{n}" if n > 1 else ""))
    return ", ".join(out)


def page_data(report: dict, shape_images: dict, failed: dict | None = None,
              folder=None) -> dict:
    """The page's data (see :func:`facedt_usd.review.page.render_page`) from a report dict;
    with ``folder``, landmark images that are not there (a run stopped before the review) are
    left out."""
    inputs = report.get("inputs", {})
    run = [("command", report.get("command")), ("stage", inputs.get("stage")),
           ("source", inputs.get("source")),
           ("targets", ", ".join(inputs.get("targets") or [])),
           ("exit code", report.get("exit_code")),
           ("units", f"metersPerUnit {inputs.get('meters_per_unit')}, up "
                     f"{inputs.get('up_axis')}")]
    err = report.get("error")
    err_text = None
    if err:
        err_text = f"{err.get('error', 'error')} (exit {err.get('exit_code')}): " \
                   f"{err.get('message')}" + (f" [{err['prim']}]" if err.get("prim") else "")
    faces = []
    for prim, info in report.get("faces", {}).items():
        name = info.get("review")
        img = f"{name}.png" if name else None
        plain = f"{name}_points.png" if name else None
        if folder is not None and img and not (Path(folder) / img).exists():
            img = plain = None
        faces.append(_face_entry(prim, info, img, plain))
    if failed:
        faces.append({"prim": failed["prim"], "role": "refused", "image": failed["image"],
                      "image_plain": failed["image"],
                      "facts": [("best view", failed.get("view")),
                                ("score", f"{failed.get('confidence', 0.0):.3f}")]})
    targets = []
    for prim, t in report.get("targets", {}).items():
        imgs = shape_images.get(prim, {})
        shapes = []
        for k, (name, s) in enumerate((t.get("shapes") or {}).items()):
            s = s or {}
            shapes.append({"name": name, "order": k,
                           "image": imgs.get(name, {}).get("image"),
                           "max_displacement_mm": s.get("max_displacement_mm"),
                           "moving_points": s.get("moving_points"),
                           "checks": s.get("checks"), "existing": s.get("existing")})
        facts = [("source", t.get("source")), ("landmark pairs", t.get("landmark_pairs")),
                 ("shapes", len(shapes))]
        status = [(s.get("checks") or {}).get("status") if isinstance(s.get("checks"), dict)
                  else None for s in shapes]
        if any(v is not None for v in status):
            facts.append(("self-checks", f"{status.count('warning')} warning(s), "
                                         f"{status.count('ok')} ok"))
        for seal in t.get("seals") or []:
            facts.append(("seal", _seal_text(seal)))
        if t.get("pieces"):
            facts.append(("pieces", _pieces_text(t["pieces"])))
        targets.append({"prim": prim, "facts": facts, "shapes": shapes})
    return {"title": f"facedt-usd review: {Path(str(inputs.get('stage') or '')).name}",
            "run": run, "error": err_text, "faces": faces,
            "findings": report.get("findings", []), "targets": targets}


def write_run_review(folder, faces: list, results: list, report, config, mm_per_unit: float,
                     metadata: dict | None = None, progress=_noop) -> None:
    """Write the whole review of a run into ``folder`` and note the files in ``report``.

    faces : list of PreparedFace (source first); results : list of TargetResult, one per target
    in the order of ``faces[1:]`` (the whole face, before any split into part prims), or empty
    (the ``landmarks`` command); report : Report; config : Config.
    """
    from facedt_usd.landmarks.detector import get_detector

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out_cfg = config.output
    detector = None
    for i, f in enumerate(faces):
        prim = f.input.prim_path
        progress("review", i, len(faces), prim)
        dis = det = None
        if f.landmarks.view == "override" and out_cfg.review_disagree > 0:
            if detector is None:
                detector = get_detector(config.landmarks.detector, config.landmarks.model)
            found = authored_disagreement(f.landmarks, detector,
                                          config.landmarks.min_confidence,
                                          out_cfg.review_disagree)
            if found is not None:
                dis, det, _ = found
                if dis.any():
                    off = np.flatnonzero(dis).tolist()
                    report.faces[prim]["authored_disagree"] = off
                    report.add("warning", prim,
                               f"authored landmarks {off} lie more than "
                               f"{out_cfg.review_disagree:g} x the eye-corner distance from "
                               "where the detector puts them; check those vertex ids (marked "
                               f"red in review/{f.review_name}.png)", "review")
        exr = folder / f"{f.review_name}.exr"
        png = folder / f"{f.review_name}.png"
        write_face_review(str(exr), str(png), f.landmarks, title=prim,
                          metadata=dict(metadata or {}, **{"facedt:prim": prim}),
                          points_png=folder / f"{f.review_name}_points.png", disagree=dis,
                          detections=det)
        report.faces[prim]["review_exr"] = str(exr)
        report.faces[prim]["review_png"] = str(png)
    sheet = folder / "contact_sheet.png"
    write_contact_sheet(str(sheet), [(f.input.prim_path,
                                      str(folder / f"{f.review_name}_points.png"))
                                     for f in faces])
    report.outputs["contact_sheet"] = str(sheet)
    images = {}
    if results and out_cfg.review_shapes:
        with report.timed("review_shapes"):
            images = write_shape_images(folder, faces[0], list(zip(faces[1:], results)),
                                        mm_per_unit, resolution=out_cfg.review_tile,
                                        threads=out_cfg.review_threads)
    for prim, entries in images.items():
        sizes = entries.pop("", {})
        se, te = sizes.get("source_eye_mm"), sizes.get("target_eye_mm")
        if se and te and not sizes.get("one_scale"):
            report.add("info", prim,
                       f"its outer eye corners are {te:.0f} mm apart against the source's "
                       f"{se:.0f} mm: if both are human-sized, check the units (metersPerUnit) "
                       "of its layer; the shape images give each face its own colour scale",
                       "review")
        for name, e in entries.items():
            shp = report.targets.get(prim, {}).get("shapes", {}).get(name)
            if shp is not None:
                shp["review_png"] = str(folder / e["image"])
    page = folder / "index.html"
    write_page(page, page_data(report.to_dict(), images))
    report.outputs["review_page"] = str(page)
    progress("review", len(faces), len(faces), "")


def write_failure_review(folder, error, report, min_confidence: float | None = None) -> bool:
    """Review of a refused face: ``<face>_failed.png`` and the page, from the best view the
    landmark stage tried.

    error : the LandmarkError; it carries ``error.review`` = {"raster": Raster, "points":
    (68, 2) pixels or None, "confidence": float, "view": str, "views_tried": [{"view",
    "confidence"}]} when the stage rendered the face (otherwise nothing is written).
    Returns True when the image was written.
    """
    info = getattr(error, "review", None)
    if not isinstance(info, dict) or info.get("raster") is None:
        return False
    folder = Path(folder)
    prim = getattr(error, "prim", None) or "face"
    name = safe_name(str(prim).strip("/").rsplit("/", 1)[-1]) + "_failed.png"
    write_failure_image(folder / name, info["raster"], info.get("points"),
                        float(info.get("confidence") or 0.0), str(info.get("view") or ""),
                        info.get("views_tried") or (), min_confidence, title=str(prim))
    report.outputs["review_failed_png"] = str(folder / name)
    page = folder / "index.html"
    data = page_data(report.to_dict(), {}, failed={
        "prim": str(prim), "image": name, "view": info.get("view"),
        "confidence": float(info.get("confidence") or 0.0)}, folder=folder)
    write_page(page, data)
    report.outputs["review_page"] = str(page)
    return True
