"""Files and directories that appear whole or not at all: hidden staging names beside the target, then a rename."""

import contextlib
import os
import secrets


def staging_name(target, purpose):
    """A fresh hidden path ``.<name>.<purpose>-<pid>-<hex>`` beside ``target``.

    On the same file system, so renames are atomic.
    """
    return target.parent / f".{target.name}.{purpose}-{os.getpid()}-{secrets.token_hex(4)}"


def write_file_whole(path, write):
    """Write a file so that it appears whole or not at all: ``write(partial_path)``, then a rename.

    Parameters
    ----------
    path : pathlib.Path
    write : callable
        Writes the file's content to the path it is given.
    """
    partial = staging_name(path, "partial")
    try:
        write(partial)
        os.replace(partial, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(partial)
