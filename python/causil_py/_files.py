"""The checks causil makes on every input file, shared by the readers."""

import os
import stat


def check_input(path: str, limit: int, what: str) -> None:
    """Raises ValueError naming ``path`` unless it is a regular file of at most ``limit``
    bytes, as ``what`` (e.g. "a recording") holds at most: a FIFO would block the reader
    forever, a directory or a device is no file to read (as causil's ``check_input``)."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise ValueError(f"{path}: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{path}: is {_kind(st.st_mode)}, not a regular file")
    if st.st_size > limit:
        raise ValueError(
            f"{path}: {st.st_size} bytes is more than {what} holds (limit {limit})"
        )


def _kind(mode: int) -> str:
    """What a file type is, in words."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"
