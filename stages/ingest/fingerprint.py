"""Content identity of a source: a full content hash and a cheap planning fingerprint.

Neither depends on file times or on the folder's location, so a copied source keeps its identity.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from stages.ingest.imagefolder import list_images
from stages.ingest.mediabase import check_path

CHUNK = 1 << 20  # 1 MiB: streaming block and the head/tail length of quick_fingerprint
_FOLDER_TAG = b"annotate-image-folder-v1\0"
_QUICK_TAG = b"annotate-quick-v1\0"


def _update_file(h, path: Path) -> None:
    with path.open("rb") as f:
        while block := f.read(CHUNK):
            h.update(block)


def content_hash(path: str | Path) -> str:
    """SHA-256 hex digest of a source's content, streamed in 1 MiB chunks (bounded memory).

    File: the digest of its bytes (equals ``sha256sum``). Folder: the digest of, for each image file in
    :func:`list_images` order, its name (UTF-8), its size and its bytes, each length-prefixed (other files in
    the folder are not part of the clip and do not count).

    Raises:
        MediaNotFound: the path does not exist.
    """
    p = check_path(path)
    h = hashlib.sha256()
    if p.is_dir():
        h.update(_FOLDER_TAG)
        for f in list_images(p):
            name = f.name.encode("utf-8", "surrogateescape")
            h.update(len(name).to_bytes(8, "big") + name + f.stat().st_size.to_bytes(8, "big"))
            _update_file(h, f)
    else:
        _update_file(h, p)
    return h.hexdigest()


def _head_tail(h, path: Path, size: int) -> None:
    with path.open("rb") as f:
        h.update(f.read(CHUNK))
        if size > CHUNK:
            f.seek(max(CHUNK, size - CHUNK))
            h.update(f.read(CHUNK))


def quick_fingerprint(path: str | Path) -> str:
    """Cheap identity for planning: reads at most 2 MiB per file and never the middle of a large file.

    File: SHA-256 hex of (size, first MiB, last MiB). Folder: SHA-256 hex of the names and sizes of all
    image files plus the first and last MiB of the first and the last image. No modification times, so a copy
    has the same fingerprint. A change that keeps the size and touches only the middle of a file larger than
    2 MiB (or a middle image of a folder) is not seen: use :func:`content_hash` for identity that matters.

    Returns:
        64 hex characters, or ``"missing"`` when the path does not exist.
    """
    p = Path(path).expanduser()
    if not p.exists():
        return "missing"
    h = hashlib.sha256(_QUICK_TAG)
    if p.is_dir():
        files = list_images(p)
        h.update(b"dir\0" + len(files).to_bytes(8, "big"))
        sizes = [f.stat().st_size for f in files]
        for f, size in zip(files, sizes, strict=True):
            name = f.name.encode("utf-8", "surrogateescape")
            h.update(len(name).to_bytes(8, "big") + name + size.to_bytes(8, "big"))
        ends = {0, len(files) - 1} if files else set()
        for k in sorted(ends):
            _head_tail(h, files[k], sizes[k])
    else:
        size = p.stat().st_size
        h.update(b"file\0" + size.to_bytes(8, "big"))
        _head_tail(h, p, size)
    return h.hexdigest()
