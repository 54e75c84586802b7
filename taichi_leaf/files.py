"""Input files, output folders and JSON for the commands: every mistake is a ValueError naming the
path (the CLI turns it into exit code 2). No taichi here.
"""

import json
import math
import os
import shutil
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib


def read_text(path, what="file"):
    """The text of a UTF-8 file (a leading BOM dropped); a missing file, a folder, a file that cannot
    be read or is not UTF-8 raises ValueError naming ``what`` and the path."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ValueError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a folder, not a {what}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: the {what} is not UTF-8 text (byte {e.start}: {e.reason}); "
                         f"save it as UTF-8") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read the {what}: {e.strerror}") from None


def read_toml(path, what="file"):
    """The tables of a TOML file (read_text's errors, and invalid TOML with its line)."""
    try:
        return tomllib.loads(read_text(path, what))
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: invalid TOML: {e}") from None


def out_file(path, what="output file"):
    """``path`` as a file to write: its folder is made; an existing folder of that name is refused."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; --out names the {what} to write")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise ValueError(f"{path}: {path.parent} is a file, not a folder") from None
    return path


def out_dir(path, overwrite=False, inputs=()):
    """``path`` as an empty output folder, made if missing. A non-empty one is refused (its files would
    mix with the new run's) unless ``overwrite``, which clears it; never a folder holding the working
    directory, the home folder or one of the ``inputs`` files."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path}: exists and is not a folder; --out names the output folder")
    entries = sorted(path.iterdir()) if path.is_dir() else []
    if entries:
        if not overwrite:
            names = ", ".join(p.name for p in entries[:5]) + (", ..." if len(entries) > 5 else "")
            raise ValueError(f"{path}: output folder is not empty ({names}); give --overwrite to clear it "
                             f"or another --out")
        here = path.resolve()
        guarded = [Path(p).resolve() for p in (Path.cwd(), Path.home(), *inputs)]
        held = [g for g in guarded if g == here or here in g.parents]
        if held:
            raise ValueError(f"{path}: --overwrite would delete {held[0]}; choose another --out")
        for p in entries:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise ValueError(f"{path}: a part of this path is a file, not a folder") from None
    return path


def _finite(obj, where, bad):
    """obj with every non-finite float replaced by None, its location appended to ``bad``."""
    if isinstance(obj, dict):
        return {k: _finite(v, f"{where}.{k}" if where else str(k), bad) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v, f"{where}[{i}]", bad) for i, v in enumerate(obj)]
    if hasattr(obj, "tolist"):                       # numpy scalars and arrays
        return _finite(obj.tolist(), where, bad)
    if isinstance(obj, float) and not math.isfinite(obj):
        bad.append(f"{where} = {obj}")
        return None
    return obj


def dumps_json(obj):
    """JSON text of a dict: JSON has no NaN or infinity, so each is written as null and listed under the
    key ``non_finite`` (where and what it was)."""
    bad = []
    clean = _finite(obj, "", bad)
    if bad:
        clean["non_finite"] = bad
    return json.dumps(clean, indent=2, allow_nan=False)


def write_json(path, obj):
    Path(path).write_text(dumps_json(obj) + "\n")
    return Path(path)


def write_atomic(path, text):
    """``text`` into ``path`` through a temporary file, synced and renamed: a kill leaves the old file or
    the new one whole, never a part."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
