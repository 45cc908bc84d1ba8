"""A run directory on any pyarrow filesystem (local disk or object storage): bytes in, bytes out, atomically."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, BinaryIO

import pyarrow.fs as pafs

from oval.paths import filesystem_for, s3_client

MAX_JSON_BYTES = 16 * 1024 * 1024  # a marker or run.json larger than this is not one OVAL wrote


@dataclass(frozen=True)
class RunStore:
    fs: pafs.FileSystem
    root: str

    @classmethod
    def open(cls, uri: str, create: bool = True) -> RunStore:
        fs, path = filesystem_for(uri)
        if create:
            fs.create_dir(path, recursive=True)
        return cls(fs, path.rstrip("/"))

    @property
    def is_local(self) -> bool:
        return isinstance(self.fs, pafs.LocalFileSystem)

    @property
    def is_s3(self) -> bool:
        return isinstance(self.fs, pafs.S3FileSystem)

    def _key(self, rel: str) -> tuple[str, str]:
        bucket, _, key = self.path(rel).partition("/")
        return bucket, key

    def path(self, *parts: str) -> str:
        return "/".join([self.root, *parts])

    def info(self, rel: str) -> pafs.FileInfo:
        return self.fs.get_file_info(self.path(rel))

    def exists(self, rel: str) -> bool:
        return self.info(rel).type == pafs.FileType.File

    def read_bytes(self, rel: str) -> bytes:
        if self.is_s3:  # one GET (pyarrow's input streams send a HEAD first)
            return _s3_read(self.path(rel), *self._key(rel))
        with self.fs.open_input_stream(self.path(rel)) as f:
            return f.read()

    def write_bytes_atomic(self, rel: str, data: bytes) -> None:
        """Write so that `rel` holds either its old content or all of `data`, never a prefix."""
        target = self.path(rel)
        parent = target.rsplit("/", 1)[0]
        if self.is_s3:
            # One PutObject whatever the size (atomic, and its ETag is the MD5 of `data`); object stores have
            # no folders to create.
            _s3_call(target, "put_object", *self._key(rel), Body=data)
            return
        self.fs.create_dir(parent, recursive=True)
        if not self.is_local:
            with self.fs.open_output_stream(target) as f:  # a PUT is atomic on object stores
                f.write(data)
            return
        # Dot-prefixed: a temp file left by a killed worker stays invisible to pyarrow's discovery and globs.
        tmp = f"{parent}/.{target.rsplit('/', 1)[1]}.tmp-{os.getpid()}"
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
        except BaseException as exc:
            # A full disk must not leave a half-written temp file eating the space the user just freed.
            if os.path.exists(tmp):
                os.remove(tmp)
            if isinstance(exc, OSError) and exc.filename is None:  # a failed flush names no file: name it
                raise OSError(exc.errno, exc.strerror, target) from exc
            raise
        _fsync_dir(parent)

    @contextlib.contextmanager
    def atomic_writer(self, rel: str) -> Iterator[BinaryIO]:
        """A file to write `rel` through, for content too large to hold in memory: `rel` then holds its old
        content or all that was written, never a prefix. On local disk a temp file beside it is fsynced and
        renamed over it; on object storage a local temp file is uploaded once complete (in parts above
        boto3's threshold: one PUT is capped at 5 GB)."""
        target = self.path(rel)
        parent = target.rsplit("/", 1)[0]
        if not self.is_local:
            with tempfile.TemporaryFile() as f:
                yield f
                f.flush()
                f.seek(0)
                if self.is_s3:
                    _s3_call(target, "upload_fileobj", *self._key(rel), Fileobj=f)
                else:
                    with self.fs.open_output_stream(target) as out:
                        shutil.copyfileobj(f, out)
            return
        self.fs.create_dir(parent, recursive=True)
        tmp = f"{parent}/.{target.rsplit('/', 1)[1]}.tmp-{os.getpid()}"
        try:
            with open(tmp, "wb") as f:
                yield f
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
        except BaseException:
            if os.path.exists(tmp):
                os.remove(tmp)
            raise
        _fsync_dir(parent)

    def remove(self, rel: str) -> None:
        if self.is_s3:  # one DELETE, which succeeds whether or not the object exists
            _s3_call(self.path(rel), "delete_object", *self._key(rel))
            return
        if self.exists(rel):
            self.fs.delete_file(self.path(rel))

    def move(self, rel: str, dest: str) -> None:
        self.fs.create_dir(self.path(dest).rsplit("/", 1)[0], recursive=True)
        self.fs.move(self.path(rel), self.path(dest))

    def list_dir(self, rel: str) -> list[str]:
        """Base names in a folder (files and folders), sorted; [] when it does not exist."""
        if self.is_local:  # names only: pyarrow's listing stats every entry (110 ms for a 40k-shard folder, 15 here)
            try:
                return sorted(os.listdir(self.path(rel)))
            except FileNotFoundError:
                return []
        selector = pafs.FileSelector(self.path(rel), allow_not_found=True)
        return sorted(info.base_name for info in self.fs.get_file_info(selector))

    def list_files(self, rel: str, recursive: bool = False) -> list[pafs.FileInfo]:
        """Files under a folder, with sizes and modification times: one listing, no reads."""
        selector = pafs.FileSelector(self.path(rel), allow_not_found=True, recursive=recursive)
        return sorted(
            (i for i in self.fs.get_file_info(selector) if i.type == pafs.FileType.File), key=lambda i: i.path
        )

    def rel(self, path: str) -> str:
        return path[len(self.root) + 1 :] if path.startswith(self.root + "/") else path

    def read_json(self, rel: str) -> Any:
        """The parsed JSON at `rel`, None when there is no such file; ValueError names the file when it is
        not JSON (truncated, binary, or too large to be one of OVAL's). One request on object storage: the
        read itself tells whether the object exists, and at most MAX_JSON_BYTES + 1 bytes are read."""
        try:
            if self.is_s3:
                data = _s3_read(self.path(rel), *self._key(rel), limit=MAX_JSON_BYTES + 1)
            else:
                with self.fs.open_input_stream(self.path(rel)) as f:
                    data = f.read(MAX_JSON_BYTES + 1)
        except FileNotFoundError:
            return None
        except OSError as exc:
            if self.info(rel).type != pafs.FileType.File:  # a folder, or gone between listing and read
                return None
            raise exc
        return self.decode_json(rel, data)

    def decode_json(self, rel: str, data: bytes) -> Any:
        """The JSON in `data` (the bytes of `rel`); ValueError naming the file when it is too large or not JSON."""
        if len(data) > MAX_JSON_BYTES:
            raise ValueError(f"{self.path(rel)}: more than {MAX_JSON_BYTES} bytes, too large for an OVAL JSON file")
        try:
            return json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{self.path(rel)}: not valid JSON ({exc})") from exc


def _fsync_dir(folder: str) -> None:
    """Make a rename inside `folder` durable: without it a crash can leave the old entry."""
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def _s3_call(path: str, method: str, bucket: str, key: str, **kwargs: Any) -> Any:
    """A boto3 call on one object, with its errors as the OSErrors pyarrow would raise: FileNotFoundError for
    a missing object (or bucket), OSError naming the object for anything else."""
    from boto3.exceptions import S3UploadFailedError
    from botocore.exceptions import BotoCoreError, ClientError

    try:
        return getattr(s3_client(), method)(Bucket=bucket, Key=key, **kwargs)
    except ClientError as exc:
        code = exc.response.get("Error", {}).get("Code", "")
        if code in ("NoSuchKey", "404", "NoSuchBucket"):
            raise FileNotFoundError(2, f"no such object ({code})", f"s3://{path}") from exc
        raise OSError(f"s3://{path}: {method} failed ({exc})") from exc
    except (BotoCoreError, S3UploadFailedError) as exc:
        raise OSError(f"s3://{path}: {method} failed ({exc})") from exc


def _s3_read(path: str, bucket: str, key: str, limit: int | None = None) -> bytes:
    """The object's bytes (at most `limit`: the body is streamed, never read past it), errors as OSErrors."""
    from botocore.exceptions import BotoCoreError

    body = _s3_call(path, "get_object", bucket, key)["Body"]
    try:
        with contextlib.closing(body):
            return body.read(limit) if limit is not None else body.read()
    except BotoCoreError as exc:  # the connection broke while the body streamed
        raise OSError(f"s3://{path}: reading failed ({exc})") from exc


__all__ = ["RunStore"]
