"""Paths taken from files OVAL did not write (golden tables, manifests) must stay inside their root."""

from __future__ import annotations

import functools
import os
import threading
import urllib.parse
from typing import Any

# The standard AWS settings OVAL reads for s3:// URIs (besides credentials, which pyarrow finds itself in
# AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY / AWS_SESSION_TOKEN, ~/.aws, or the instance metadata).
S3_SETTINGS = ("AWS_ENDPOINT_URL_S3", "AWS_ENDPOINT_URL", "AWS_REGION", "AWS_DEFAULT_REGION")


def filesystem_for(uri: str) -> tuple[Any, str]:
    """The pyarrow filesystem and path for a local path or a URI (s3://, gs://, file://, ...).

    pyarrow ignores `AWS_ENDPOINT_URL` (apache/arrow#49643), so for s3:// OVAL reads the endpoint and region
    from the standard variables itself: the same settings reach MinIO, Ceph, moto or AWS. One filesystem per
    setting is kept for the process, so reading many images does not build a client per image."""
    import pyarrow.fs as pafs

    if uri.startswith("s3://"):
        return _s3(tuple(os.environ.get(k) for k in S3_SETTINGS)), uri[len("s3://") :].rstrip("/")
    if "://" in uri:
        return pafs.FileSystem.from_uri(uri)
    return pafs.LocalFileSystem(), os.path.abspath(uri)


@functools.lru_cache(maxsize=8)
def _s3(settings: tuple[str | None, ...]) -> Any:
    import pyarrow.fs as pafs

    endpoint_s3, endpoint, region, default_region = settings
    kwargs: dict[str, Any] = {"region": region or default_region or "us-east-1"}
    if endpoint_s3 or endpoint:
        url = urllib.parse.urlsplit(endpoint_s3 or endpoint)
        kwargs.update(endpoint_override=url.netloc + url.path.rstrip("/"), scheme=url.scheme or "https")
    # A small write is one PutObject (not a three-request multipart upload), so its ETag is the MD5 of its
    # bytes, which lets a listing check content; and no "directory" objects are probed or created.
    kwargs.update(allow_delayed_open=True, check_directory_existence_before_creation=False)
    return pafs.S3FileSystem(**kwargs)


_BOTO_LOCK = threading.Lock()


def s3_client() -> Any:
    """A boto3 S3 client on the same settings as `filesystem_for` (one per process and setting; boto3
    clients are thread-safe, their creation is not). OVAL uses it where pyarrow has no API: listings with
    ETags, and conditional PUTs (the lease)."""
    with _BOTO_LOCK:
        return _boto(tuple(os.environ.get(k) for k in S3_SETTINGS))


@functools.lru_cache(maxsize=8)
def _boto(settings: tuple[str | None, ...]) -> Any:
    import boto3
    from botocore.config import Config

    endpoint_s3, endpoint, region, default_region = settings
    config = Config(max_pool_connections=32, retries={"mode": "standard", "max_attempts": 5})
    return boto3.session.Session().client(
        "s3",
        endpoint_url=endpoint_s3 or endpoint or None,
        region_name=region or default_region or "us-east-1",
        config=config,
    )


def display_path(path: str) -> str:
    """`path` as a person would type it here: relative when it lies under the working directory."""
    if "://" in path:
        return path
    here = os.getcwd()
    full = os.path.abspath(path)
    return os.path.relpath(full, here) if full == here or full.startswith(here + os.sep) else full


class UnsafePath(ValueError):
    """A relative path from a table or index that is absolute or escapes its root."""


class InsideRoot:
    """`resolve_inside` for many paths under one root: the root and each folder the paths name are resolved
    once (a golden set's 4,000 images in one folder, a shard's frames in one scene), where a `realpath` of
    each path costs a `lstat` per component of it. Keep one for a batch of paths, not for hours: a folder
    replaced by a link meanwhile is not seen."""

    def __init__(self, root: str) -> None:
        self.root = root
        self.base = os.path.realpath(root)
        self._folders: dict[str, str] = {"": self.base}

    def resolve(self, rel: str, what: str = "path") -> str:
        """`root/rel` as a real path, or UnsafePath if `rel` is absolute, has '..', or a symlink leads outside."""
        if not rel or os.path.isabs(rel) or rel.startswith(("/", "\\")) or "\\" in rel:
            raise UnsafePath(f"{what} {rel!r} must be a relative POSIX path inside {self.root}")
        if ".." in rel.split("/"):
            raise UnsafePath(f"{what} {rel!r} must not contain '..'")
        folder, _, name = rel.rpartition("/")
        real = self._folders.get(folder)
        if real is None:
            real = self._folders[folder] = os.path.realpath(os.path.join(self.base, folder))
        full = os.path.join(real, name)
        if not name or os.path.islink(full):  # the file itself is a link (or `rel` names a folder): follow it
            full = os.path.realpath(full)
        if os.path.commonpath([self.base, full]) != self.base:
            raise UnsafePath(f"{what} {rel!r} resolves outside {self.root} (through a symlink)")
        return full


def resolve_inside(root: str, rel: str, what: str = "path") -> str:
    """`root/rel` as a real path, or UnsafePath if `rel` is absolute, has '..', or a symlink leads outside."""
    return InsideRoot(root).resolve(rel, what)


__all__ = ["InsideRoot", "UnsafePath", "display_path", "filesystem_for", "resolve_inside", "s3_client"]
