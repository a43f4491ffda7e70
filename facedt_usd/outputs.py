"""The output folder of one run: filled through a staging folder and committed by renames as the
very last step. (Whether the folder is usable is the ``output-folder`` input rule's job,
:mod:`facedt_usd.checks.job`, run before any work.)

A complete run leaves in ``OUTDIR``::

    <stem>.facedt.usda        the wrapper (open this one)
    <stem>.facedt.usdc        the delta layer
    <stem>.facedt.input.usdc  only for an in-memory input stage: the flattened input
    review/                   review images (when ``output.review``)
    timings.json              wall times of the run (the one output that is not deterministic)
    report.json               how the run ended; always written, last

Every file is first written under its final name inside ``OUTDIR/.facedt-staging-<random>/``
(same file system, so a rename is atomic), checked, and only then renamed into place, with SIGINT
held back during the renames. A run that stops for any reason (an error, a cancel, SIGINT, an
exception from a callback) removes its staging folder and the layers an earlier run left at the
final names, so ``OUTDIR`` never pairs layers with a report that did not produce them; it then
writes ``report.json`` with the run's ``status``. Files are created with the process umask
(``0644`` under umask 022).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import tempfile
import threading
from contextlib import contextmanager

from facedt_usd.errors import AuthoringError

__all__ = ["OutputFolder", "REPORT", "TIMINGS", "REVIEW", "STAGING_PREFIX", "umask",
           "replacing", "write_json"]

log = logging.getLogger(__name__)

REPORT = "report.json"
TIMINGS = "timings.json"
REVIEW = "review"
STAGING_PREFIX = ".facedt-staging-"
_REVIEW_SUFFIXES = (".exr", ".png", ".html")


def umask() -> int:
    """The process umask, read without changing it where the OS allows (Linux)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)  # elsewhere: the classic set-and-restore
    os.umask(old)
    return old


@contextmanager
def replacing(path):
    """Write a file whole or not at all: yields a temporary path in the same folder (made with
    its parents); when the block ends normally the file gets the umask's permissions (not
    mkstemp's 0600) and is renamed onto ``path``; otherwise it is removed."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    stem, ext = os.path.splitext(os.path.basename(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=ext, dir=folder)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_json(path: str, data: dict) -> None:
    """Write ``data`` as indented, key-sorted JSON, whole or not at all (:func:`replacing`)."""
    with replacing(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=2, sort_keys=True, allow_nan=False)
        fh.write("\n")


@contextmanager
def _sigint_held():
    """Hold SIGINT back for the duration of the block (main thread only) and deliver it after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got = []
    previous = signal.signal(signal.SIGINT, lambda *a: got.append(a))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if got and callable(previous):
            previous(*got[0])
        elif got and previous == signal.SIG_DFL:
            raise KeyboardInterrupt


class OutputFolder:
    """``OUTDIR`` of one run.

    Parameters
    ----------
    outdir : str
        The output folder (created when missing).
    names : sequence of str
        The file names the run writes besides ``review/``, ``timings.json`` and ``report.json``
        (the wrapper, the delta, a flattened input).
    """

    def __init__(self, outdir: str, names=()):
        self.root = os.path.abspath(os.fspath(outdir))
        self.names = tuple(names)
        self.staging: str | None = None
        self.committed = False  # set once every output is in place
        self.ready = False  # set by the caller once the folder and the input passed the checks
        self.input = None  # the run's facedt_usd.usd.inputs.InputRef

    def open(self) -> str:
        """Create the staging folder; returns its path."""
        if self.staging is None:
            try:
                self.staging = tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.root)
            except OSError as exc:
                raise AuthoringError(f"cannot write in the output folder ({exc.strerror}); "
                                     "choose another -o OUTDIR", prim=self.root) from None
        return self.staging

    # -- paths -----------------------------------------------------------------------------
    def staged(self, name: str) -> str:
        """Path of ``name`` (relative to OUTDIR) inside the staging folder."""
        return os.path.join(self.open(), name)

    def final(self, name: str) -> str:
        return os.path.join(self.root, name)

    def relative(self, path: str) -> str:
        """``path`` (staged or final) relative to OUTDIR, with ``/`` separators: the form every
        path in report.json takes."""
        path = os.path.abspath(os.fspath(path))
        base = self.staging if self.staging and _inside(path, self.staging) else self.root
        return os.path.relpath(path, base).replace(os.sep, "/")

    # -- the end of a run ------------------------------------------------------------------
    def commit(self, report_data: dict, timings: dict | None = None) -> None:
        """Rename every staged output into place, then write ``report.json`` (SIGINT held
        back meanwhile). A staged ``review/`` replaces the whole earlier folder."""
        staging = self.open()
        with _sigint_held():
            if timings is not None:
                write_json(os.path.join(staging, TIMINGS), timings)
            moved = []
            try:
                for name in (*self.names, REVIEW, TIMINGS):
                    src = os.path.join(staging, name)
                    if not os.path.lexists(src):
                        continue
                    dst = self.final(name)
                    if os.path.isdir(src):
                        if os.path.isdir(dst):
                            os.rename(dst, os.path.join(staging, name + ".previous"))
                        os.rename(src, dst)
                    else:
                        os.replace(src, dst)
                    moved.append(dst)
                write_json(self.final(REPORT), report_data)
                self.committed = True
            except OSError as exc:
                for dst in moved:
                    _remove(dst)
                raise AuthoringError(f"cannot move the outputs into place ({exc}); check the "
                                     "folder", prim=self.root) from None
            finally:
                self.discard()

    def abandon(self, report_data: dict, keep_review: bool = False) -> bool:
        """End a run that did not complete: drop the staging folder and every output an earlier
        run left at the final names (the layers, timings.json, and review/ when it holds only
        review images and pages), then write ``report.json``. ``keep_review``: the staged
        ``review/`` holds the review of a refused face (written after the run stopped) and
        replaces the earlier one. Nothing but the report is touched when the run was refused
        before it started (:attr:`ready` unset: an earlier layer may be what the input
        composes).
        Returns False when the report could not be written."""
        staged_review = os.path.join(self.staging, REVIEW) if self.staging else None
        if self.ready:
            for name in (*self.names, TIMINGS):
                path = self.final(name)
                if os.path.isfile(path) or os.path.islink(path):
                    _remove(path)
            review = self.final(REVIEW)
            if os.path.isdir(review) and _only_review_files(review):
                shutil.rmtree(review, ignore_errors=True)
            if keep_review and staged_review and os.path.isdir(staged_review) \
                    and not os.path.lexists(review):
                try:
                    os.rename(staged_review, review)
                except OSError as exc:
                    log.warning("could not keep the review of the refused face (%s)", exc)
        self.discard()
        try:
            os.makedirs(self.root, exist_ok=True)
            if not os.path.isdir(self.final(REPORT)):
                write_json(self.final(REPORT), report_data)
                return True
        except OSError as exc:
            log.warning("could not write %s (%s)", self.final(REPORT), exc)
        return False

    def discard(self) -> None:
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None


def _only_review_files(folder: str) -> bool:
    """Whether every file under ``folder`` is a review image or page (so it is ours to clear)."""
    return all(n.endswith(_REVIEW_SUFFIXES) for _, _, files in os.walk(folder) for n in files)


def _inside(path: str, folder: str) -> bool:
    return os.path.commonpath([path, os.path.abspath(folder)]) == os.path.abspath(folder)


def _remove(path: str) -> None:
    try:
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.unlink(path)
    except OSError as exc:
        log.warning("could not remove %s (%s)", path, exc)
