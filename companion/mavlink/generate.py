"""Generate the SM2P dialect module with pymavlink's mavgen, once, into the on-disk cache.

The generated Python module is written under `$SM2P_CACHE_DIR/mavlink/` (else `~/.cache/sm2p/mavlink/`,
the rule of `scenarios.cache.cache_dir`, read here because this layer imports nothing else of ours; never into
site-packages nor into the repository's tracked files), named after a hash of everything it is made
from: our XML, the XML files it includes (pymavlink's common.xml and its includes) and the pymavlink
version. A changed XML or a pymavlink upgrade therefore regenerates it; two processes generating at the
same time each write a temporary file and atomically rename it, so a reader never sees half a module.
"""
from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import pymavlink
from pymavlink.generator import mavgen, mavparse

from companion.mavlink import XML_PATH
from companion.mavlink.errors import DialectError

DIALECT_NAME = "sm2p"
PYMAVLINK_XML_DIR = Path(pymavlink.__file__).parent / "dialects" / "v20"
_INCLUDE = re.compile(r"<include>\s*([^<\s]+)\s*</include>")


def cache_root() -> Path:
    """`$SM2P_CACHE_DIR`, else `~/.cache/sm2p` (the project's cache; a test pins it equal to
    `scenarios.cache.cache_dir()`)."""
    root = os.environ.get("SM2P_CACHE_DIR")
    path = Path(root) if root else Path.home() / ".cache" / "sm2p"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _include_closure(xml: Path) -> list[Path]:
    """The XML files `xml` includes, recursively, resolved in pymavlink's v20 dialect directory."""
    seen: dict[str, Path] = {}
    todo = _INCLUDE.findall(xml.read_text(encoding="utf-8"))
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = PYMAVLINK_XML_DIR / name
        if not path.exists():
            raise DialectError(f"{xml.name}: <include>{name}</include> not found in {PYMAVLINK_XML_DIR}")
        seen[name] = path
        todo.extend(_INCLUDE.findall(path.read_text(encoding="utf-8")))
    return [seen[k] for k in sorted(seen)]


def source_hash(xml: Path = XML_PATH) -> str:
    h = hashlib.sha256()
    h.update(getattr(pymavlink, "__version__", "unknown").encode())
    for path in (xml, *_include_closure(xml)):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def module_path(xml: Path = XML_PATH) -> Path:
    return cache_root() / "mavlink" / f"{DIALECT_NAME}_{source_hash(xml)}.py"


def generate(xml: Path, out: Path) -> None:
    """Run mavgen (MAVLink 2, Python 3) on `xml`; write the module atomically to `out`."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="sm2p-mavgen-") as tmp:
        # mavgen resolves <include> relative to the including file: put our XML beside the copies.
        tmpdir = Path(tmp)
        shutil.copy(xml, tmpdir / xml.name)
        for inc in _include_closure(xml):
            shutil.copy(inc, tmpdir / inc.name)
        target = tmpdir / f"{DIALECT_NAME}.py"
        opts = mavgen.Opts(str(target), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=True)
        noise = io.StringIO()
        try:
            with contextlib.redirect_stdout(noise), contextlib.redirect_stderr(noise):
                ok = mavgen.mavgen(opts, [str(tmpdir / xml.name)])
        except SystemExit:  # mavgen exits on a validation error
            ok = False
        if not ok or not target.exists():
            raise DialectError(f"{xml}: mavgen failed:\n{noise.getvalue()[-2000:]}")
        # scenarios.atomic's rule, written out: this layer imports nothing else of ours.
        fd, partial = tempfile.mkstemp(dir=out.parent, prefix=out.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(target.read_bytes())
            os.replace(partial, out)
        except BaseException:
            if os.path.exists(partial):
                os.unlink(partial)
            raise


def load(xml: Path = XML_PATH) -> ModuleType:
    """Import the generated module, generating it first when the cache has no current copy."""
    path = module_path(xml)
    if not path.exists():
        generate(xml, path)
    name = f"companion.mavlink._generated_{path.stem}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    try:
        exec(_code(path), module.__dict__)
    except Exception:
        # A corrupted cache entry (e.g. a disk error): rebuild it once.
        generate(xml, path)
        exec(_code(path), module.__dict__)
    sys.modules[name] = module
    return module


def _read_compiled(compiled: Path, key: bytes):
    """The code object stored under `key`, or None when the copy is missing, stale or unreadable
    (then the caller compiles the source again)."""
    import marshal

    try:
        data = compiled.read_bytes()
    except OSError:
        return None
    if not data.startswith(key):
        return None
    try:
        return marshal.loads(data[len(key):])
    except (ValueError, EOFError, TypeError):
        return None


def _code(path: Path):
    """The generated module's code object, compiled once: its 1.8 MB of source take ~0.4 s to compile,
    and Python keeps no bytecode for it where PYTHONDONTWRITEBYTECODE is set (the companion must be on
    the link within 2 s of its start). The compiled copy is keyed by Python's bytecode magic and the
    source's size and mtime; a stale or unreadable one is compiled again."""
    import marshal

    stat = path.stat()
    key = importlib.util.MAGIC_NUMBER + f"{stat.st_size}:{stat.st_mtime_ns}\n".encode()
    compiled = path.with_suffix(".code")
    cached = _read_compiled(compiled, key)
    if cached is not None:
        return cached
    code = compile(path.read_bytes(), str(path), "exec")
    partial = compiled.with_name(f"{compiled.name}.{os.getpid()}.tmp")
    try:
        partial.write_bytes(key + marshal.dumps(code))
        os.replace(partial, compiled)
    except OSError:
        with contextlib.suppress(OSError):
            partial.unlink()
    return code
