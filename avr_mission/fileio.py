"""Atomic output: write to a temporary file beside the target, then rename.

A failure at any point leaves either the old file or no file, never half of one.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from avr_mission.errors import AvrMissionError

log = logging.getLogger(__name__)


class OutputError(AvrMissionError):
    """An output path cannot be written."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _check_parent(path: Path) -> None:
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"{parent}: cannot create output folder ({exc.strerror}); choose a writable --out"
        ) from exc
    if not os.access(parent, os.W_OK):
        raise OutputError(f"{parent}: output folder is not writable; choose a writable --out")


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO]:
    """Open a temporary file next to ``path``; on success rename it over ``path``."""
    target = Path(path)
    _check_parent(target)
    binary = "b" in mode
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, mode, encoding=None if binary else encoding) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual mode
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def read_json(path: Path, error: type[AvrMissionError], missing: str) -> Any:
    """The JSON document at ``path``; ``error`` names the file when it is missing (``missing``
    says what to do) or not readable JSON."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{path}: {missing}") from None
    except (OSError, ValueError) as exc:
        raise error(f"{path}: not readable JSON ({exc})") from None


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically and return the path."""
    with atomic_open(path, "w") as handle:
        handle.write(text)
    return Path(path)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path."""
    with atomic_open(path, "wb", encoding=None) as handle:
        handle.write(data)
    return Path(path)


class StagedDir:
    """Stage several outputs in a hidden temp folder and move them into ``out`` together.

    Use as a context manager: files are written under :attr:`path`; on a clean exit every file
    is renamed into ``out``; on an exception nothing is moved and the stage is removed.
    ``stale``: the names of the files this output owns in ``out`` (e.g. mission files); on a
    clean exit those the stage did not write are removed, so an earlier run's ``mission.plan``
    is not left beside today's ``mission_1.plan`` and ``mission_2.plan``.

    A staged folder replaces the earlier run's folder of its name whole (a tiled plan's
    ``tiles/``), so no tile of an earlier cut is left among today's. Where the earlier folder
    holds files this run did not write (a flight log beside a tile's mission), it is kept as
    ``<name>.earlier`` (``.earlier-2``, ...) with a warning, never deleted.
    """

    def __init__(self, out: str | Path, stale: re.Pattern[str] | None = None) -> None:
        self.out = Path(out)
        _check_parent(self.out / "x")
        self.path = Path(tempfile.mkdtemp(prefix=".stage-", dir=self.out))
        self.stale = stale

    def __enter__(self) -> StagedDir:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        try:
            if exc_type is None:
                written = set()
                for item in sorted(self.path.iterdir()):
                    target = self.out / item.name
                    if item.is_dir() and target.is_dir() and not target.is_symlink():
                        self._replace_dir(item, target)
                    else:
                        os.replace(item, target)
                    written.add(item.name)
                if self.stale is not None:
                    for old in sorted(self.out.iterdir()):
                        if self.stale.match(old.name) and old.name not in written and old.is_file():
                            log.info("removing stale %s from an earlier run", old)
                            old.unlink()
        finally:
            shutil.rmtree(self.path, ignore_errors=True)

    def _replace_dir(self, new: Path, target: Path) -> None:
        """Put the staged folder ``new`` in place of ``target``; keep ``target`` aside as
        ``<name>.earlier`` where it holds files ``new`` does not name (the user's)."""
        ours = {p.name for p in new.rglob("*") if p.is_file()}
        theirs = sorted(
            p.relative_to(target)
            for p in target.rglob("*")
            if p.is_file()
            and p.name not in ours
            and not (self.stale is not None and self.stale.match(p.name))
        )
        aside = Path(tempfile.mkdtemp(prefix=".earlier-", dir=self.out))
        parked = aside / target.name
        os.replace(target, parked)
        try:
            os.replace(new, target)
        except BaseException:
            os.replace(parked, target)
            aside.rmdir()
            raise
        if theirs:
            kept = self.out / f"{target.name}.earlier"
            n = 1
            while kept.exists():
                n += 1
                kept = self.out / f"{target.name}.earlier-{n}"
            os.replace(parked, kept)
            log.warning(
                "%s: the earlier run's folder holds %d file(s) this run did not write "
                "(%s%s); it is kept as %s, delete it when they are no longer needed",
                target,
                len(theirs),
                theirs[0],
                ", ..." if len(theirs) > 1 else "",
                kept,
            )
        shutil.rmtree(aside, ignore_errors=True)
