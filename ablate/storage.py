"""Where run state lives: checkpoints and event journals, on a local path or an object store.

``--storage`` / ``$ABLATE_STORAGE`` names it (default: the work directory). Any fsspec URI is
accepted as long as runs can hold an exclusive lease there (:mod:`ablate.execution.lease`):

- a local path or ``file://`` (also NFS and other mounts every node sees): workers read and
  write ``<storage>/runs/<key>/`` in place, under a file lock, exactly as without the setting;
- ``s3://bucket/prefix`` (AWS, MinIO, Ceph, moto; ``$AWS_ENDPOINT_URL`` and the usual AWS
  variables configure it, on the driver and on every node): a worker trains in a fresh scratch
  directory of its node, downloads the run's checkpoint and journal from storage first, uploads
  both after every checkpoint, and returns the checkpoint's URI, which the driver (the only
  MLflow writer) reads back from storage to log it. Nothing needs a path both machines see.

Other schemes (``gs://``, ``az://``, ...) are refused until their lease is written: fsspec can
move their files, but without a conditional write two workers could own one run. For the same
reason a study refuses an object store that ignores ``If-None-Match`` / ``If-Match`` on PUT
(:func:`probe_conditional_writes`, a probe object written and deleted once per process):
S3-compatible stores differ there, and one that ignores them would let a second writer in.
"""

from __future__ import annotations

import functools
import os
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from ablate.redact import redact

LEASE_SCHEMES = ("file", "s3")  # schemes whose run lease is implemented (see module docstring)
_PACKAGES = {"s3": "s3fs"}


class StorageError(ValueError):
    """A storage URI that cannot hold run state (a user mistake: one line, exit code 2)."""


class PreconditionFailed(RuntimeError):
    """A conditional write lost: the object is not (or no longer) what the writer last saw."""


def precondition_failed(error: BaseException) -> bool:
    """True for S3's 412 PreconditionFailed / 409 ConditionalRequestConflict (s3fs wraps them
    as FileExistsError or OSError; the botocore error is the cause)."""
    cause = error.__cause__ or error
    response = getattr(cause, "response", None) or {}
    code = response.get("Error", {}).get("Code")
    status = response.get("ResponseMetadata", {}).get("HTTPStatusCode")
    if code in ("PreconditionFailed", "ConditionalRequestConflict") or status in (409, 412):
        return True
    return isinstance(error, FileExistsError) and error.__cause__ is None


def _scheme(uri: str) -> str:
    parsed = urlparse(uri)
    # "C:\\x" style drive letters and plain paths have no (or a one-letter) scheme.
    return parsed.scheme.lower() if len(parsed.scheme) > 1 else "file"


def is_local(uri: str) -> bool:
    return _scheme(uri) == "file"


def check_storage(uri: str) -> str:
    """``uri`` normalised (a local path made absolute, no trailing slash) or a StorageError."""
    text = uri.strip()
    shown = repr(redact(uri))  # messages name the storage, never its credentials
    if not text:
        raise StorageError("storage '': empty; give a local path or a URI such as s3://bucket/dir")
    scheme = _scheme(text)
    if scheme == "file":
        path = Path(urlparse(text).path if text.startswith("file:") else text)
        path = path.expanduser().resolve()
        if path.exists() and not path.is_dir():
            raise StorageError(f"storage {shown}: {path} exists and is not a directory")
        return str(path)
    import fsspec

    if scheme not in fsspec.available_protocols():
        raise StorageError(
            f"storage {shown}: unknown scheme {scheme!r} (a local path, file://, or s3://bucket/dir)"
        )
    if scheme not in LEASE_SCHEMES:
        raise StorageError(
            f"storage {shown}: {scheme}:// has no run lease yet (it needs conditional writes); "
            f"use a local/NFS path or s3://"
        )
    if not urlparse(text).netloc:
        raise StorageError(f"storage {shown}: no bucket named (e.g. {scheme}://bucket/dir)")
    try:
        fsspec.get_filesystem_class(scheme)
    except ImportError:
        pkg = _PACKAGES.get(scheme, scheme)
        raise StorageError(
            f"storage {shown}: needs the {pkg} package on the driver and every node "
            f"(pip install {pkg})"
        ) from None
    return text.rstrip("/")


def join(uri: str, *parts: str) -> str:
    """``uri/part/...`` for URIs and local paths alike."""
    if is_local(uri):
        return str(Path(uri).joinpath(*parts))
    return "/".join([uri.rstrip("/"), *parts])


@dataclass(frozen=True)
class Store:
    """File transfer to and from one storage location (fsspec; created where it is used)."""

    uri: str

    @property
    def local(self) -> bool:
        return is_local(self.uri)

    def _fs(self) -> tuple[Any, str]:
        import fsspec

        fs, path = fsspec.core.url_to_fs(self.uri)
        fs.invalidate_cache()  # fsspec instances are shared: never trust an old listing
        return fs, path

    def url(self, name: str) -> str:
        return join(self.uri, name)

    def exists(self, name: str) -> bool:
        fs, root = self._fs()
        return bool(fs.exists(f"{root}/{name}"))

    def download(self, name: str, dest: Path) -> bool:
        """Copy ``name`` to ``dest``; False when storage has no such file."""
        fs, root = self._fs()
        src = f"{root}/{name}"
        if not fs.exists(src):
            return False
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(dest.name + ".part")
        fs.get_file(src, str(tmp))
        os.replace(tmp, dest)
        return True

    # ------------------------------------------------ object stores: conditional writes
    def _object(self, name: str) -> tuple[Any, str, str]:
        fs, root = self._fs()
        bucket, _, prefix = root.partition("/")
        return fs, bucket, "/".join(p for p in (prefix, name) if p)

    def read(self, name: str) -> tuple[bytes, str] | None:
        """An object's bytes and ETag (one GET: both of the same version); None if absent."""
        from fsspec.asyn import sync

        fs, bucket, key = self._object(name)

        async def get() -> tuple[bytes, str]:
            out = await fs._call_s3("get_object", Bucket=bucket, Key=key)
            try:
                return await out["Body"].read(), str(out["ETag"])
            finally:
                out["Body"].close()

        try:
            return sync(fs.loop, get)
        except FileNotFoundError:
            return None

    def write(self, name: str, data: bytes, if_match: str | None) -> str:
        """Put ``name`` only if it still has ETag ``if_match`` (None: only if it is absent);
        its new ETag, or PreconditionFailed."""
        fs, bucket, key = self._object(name)
        condition = {"IfMatch": if_match} if if_match else {"IfNoneMatch": "*"}
        try:
            out = fs.call_s3("put_object", Bucket=bucket, Key=key, Body=data, **condition)
        except (OSError, ValueError) as e:
            if precondition_failed(e) or (if_match and isinstance(e, FileNotFoundError)):
                raise PreconditionFailed(f"{self.url(name)} changed since it was read") from e
            raise
        return str(out["ETag"])

    def names(self, under: str) -> list[str]:
        """Names of the files below ``under`` (relative to this store)."""
        fs, root = self._fs()
        try:
            found = fs.find(f"{root}/{under}")
        except FileNotFoundError:
            return []
        return [f[len(root) + 1 :] for f in found]

    def delete(self, name: str) -> None:
        fs, root = self._fs()
        fs.rm_file(f"{root}/{name}")

    def upload(self, src: Path, name: str) -> None:
        """Put ``src`` at ``name`` (object stores replace an object atomically)."""
        fs, root = self._fs()
        if self.local:
            target = Path(root) / name
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = target.with_name(target.name + ".part")
            shutil.copyfile(src, tmp)
            os.replace(tmp, target)
        else:
            fs.put_file(str(src), f"{root}/{name}")


@functools.cache
def probe_conditional_writes(uri: str) -> None:
    """Refuse (StorageError) an object store that does not honour ``If-None-Match: *`` and
    ``If-Match`` on PUT: the run lease and the journal's fencing rest on them. A probe object
    is written, overwritten conditionally and deleted; local storage needs no probe."""
    if is_local(uri):
        return
    store, name = Store(uri), f".ablate-probe-{uuid.uuid4().hex}"
    shown = repr(redact(uri))

    def refused(header: str) -> StorageError:
        return StorageError(
            f"storage {shown}: the object store ignores {header} on PUT, so two workers could "
            f"own one run; use a store with S3 conditional writes (AWS S3, MinIO) or a local path"
        )

    etag = store.write(name, b"1", None)
    try:
        for header, condition in (("If-None-Match", None), ("If-Match", '"0-not-an-etag"')):
            try:
                store.write(name, b"2", condition)
            except PreconditionFailed:
                continue
            raise refused(header)
        try:
            store.write(name, b"3", etag)
        except PreconditionFailed:
            raise refused("a matching If-Match") from None
    finally:
        store.delete(name)


def fetch(url: str, dest_dir: Path) -> Path | None:
    """Download the file at ``url`` (a local path or a storage URI) into ``dest_dir``; its local
    path, or None when it does not exist. The driver uses it to log a worker's checkpoint.

    ``url#sha256=<hex>`` also checks the download against that checksum (the one the run's
    journal recorded): a damaged copy reads as missing, not as a checkpoint."""
    url, _, fragment = url.partition("#sha256=")
    if is_local(url):
        path = Path(urlparse(url).path if url.startswith("file:") else url)
        return path if path.is_file() else None
    parent, _, name = url.rpartition("/")
    dest = dest_dir / name
    if not Store(parent).download(name, dest):
        return None
    if fragment:
        import hashlib

        if hashlib.sha256(dest.read_bytes()).hexdigest() != fragment:
            return None
    return dest
