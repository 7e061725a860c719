"""The MCAP files of a bag: their names in split order, the compression names, and the
unbuffered sink both the writer and the repair write through."""
from __future__ import annotations

import errno
import os
from pathlib import Path
import re

from mcap.writer import CompressionType

COMPRESSION = {'none': CompressionType.NONE, '': CompressionType.NONE,
               'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}
LIBRARY = 'mre_control bag writer (mcap-python)'
_INDEX = re.compile(r'_(\d+)\.mcap$')


def file_index(name: str) -> int:
    """The split index of ``<name>_<i>.mcap`` (-1 if the name has none)."""
    match = _INDEX.search(name)
    return int(match.group(1)) if match else -1


def mcap_files(bag_dir: Path) -> list[Path]:
    """The bag's ``.mcap`` files in split order."""
    files = [p for p in Path(bag_dir).glob('*.mcap') if p.is_file()]
    return sorted(files, key=lambda p: (file_index(p.name), p.name))


class DiskFull(OSError):
    """The file system has no room for what a bag file must be able to take next; raised
    before anything of it was written, so the file can still be finished."""

    def __init__(self, path: Path):
        super().__init__(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


_FALLOC_FL_KEEP_SIZE = 1


def _fallocate():
    """libc's ``fallocate`` (Linux), or None."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.fallocate
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int64, ctypes.c_int64]
    fn.restype = ctypes.c_int
    return fn


class _Sink:
    """Unbuffered file with ``tell()``: every write reaches the OS at once.

    :meth:`reserve` allocates the file's blocks ahead of its end without changing its
    size (``fallocate`` with ``FALLOC_FL_KEEP_SIZE``: a killed writer leaves no zeros),
    so what is written into them cannot fail for want of room; :meth:`close` gives back
    what was not used. Where the file system cannot do that, nothing is reserved.
    """

    def __init__(self, path: Path, do_fsync: bool):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0
        self._fsync = do_fsync
        self._allocated = 0
        self._falloc = _fallocate()

    def reserve(self, end: int) -> bool:
        """Make sure bytes up to offset ``end`` are allocated; False if the file system
        has no room for them (True where reserving is not supported)."""
        if end <= self._allocated or self._falloc is None:
            return True
        import ctypes
        if self._falloc(self._fd, _FALLOC_FL_KEEP_SIZE, 0, end) == 0:
            self._allocated = end
            return True
        err = ctypes.get_errno()
        if err in (errno.ENOSPC, errno.EDQUOT):
            return False
        self._falloc = None            # (EOPNOTSUPP, ENOSYS, EINVAL): not here
        return True

    @property
    def allocated(self) -> int:
        """The offset up to which the file's blocks are reserved [bytes]."""
        return self._allocated

    @property
    def reserving(self) -> bool:
        """True where :meth:`reserve` allocates (the file system supports it)."""
        return self._falloc is not None

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        if self._fsync:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            try:
                if self._allocated > self._pos:
                    os.ftruncate(self._fd, self._pos)   # the unused reserve goes back
                if self._fsync:
                    os.fsync(self._fd)
            finally:
                os.close(self._fd)
                self._fd = -1
