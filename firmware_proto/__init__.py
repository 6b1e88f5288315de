"""The wire protocol shared with robot firmware (MAVLink dialect, generated bindings).

`envid.xml` is the only place a message is defined. The Python bindings are generated from it
with pymavlink's generator on first use, into a cache folder keyed by the hash of the XML (and
of the pymavlink version), so they can never be stale or hand-edited in the checkout; C headers
are generated on demand with `generate_c`. The cache folder is `$ENVID_CACHE_DIR`, else
`$XDG_CACHE_HOME/envid`, else `~/.cache/envid`.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import io
import os
import py_compile
import re
import shutil
import sys
import tempfile
from pathlib import Path
from types import ModuleType

XML_PATH = Path(__file__).with_name("envid.xml")
MODULE_NAME = "firmware_proto.envid"
#: MAVLink message ids reserved for envid's own messages (inclusive).
PRIVATE_ID_RANGE = (44000, 44099)


def _pymavlink_dialects_dir() -> Path:
    import pymavlink

    return Path(pymavlink.__file__).parent / "dialects" / "v20"


def _pymavlink_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pymavlink")
    except PackageNotFoundError:
        return "unknown"


def xml_hash() -> str:
    """sha256 of the dialect XML and the generator's version: the key of the generated code."""
    h = hashlib.sha256(XML_PATH.read_bytes())
    h.update(_pymavlink_version().encode())
    return h.hexdigest()


def _stage_xml(folder: Path) -> Path:
    """Copy envid.xml and, recursively, the pymavlink XMLs it includes into `folder`."""
    shutil.copyfile(XML_PATH, folder / XML_PATH.name)
    pending = [folder / XML_PATH.name]
    while pending:
        text = pending.pop().read_text(encoding="utf-8")
        for name in re.findall(r"<include>\s*([^<\s]+)\s*</include>", text):
            if not (folder / name).exists():
                shutil.copyfile(_pymavlink_dialects_dir() / name, folder / name)
                pending.append(folder / name)
    return folder / XML_PATH.name


def _run_mavgen(language: str, output: Path) -> None:
    from pymavlink.generator import mavgen

    with tempfile.TemporaryDirectory() as tmp:
        xml = _stage_xml(Path(tmp))
        opts = mavgen.Opts(str(output), wire_protocol="2.0", language=language, validate=False)
        # the generator reports progress on stdout; keep the caller's output clean
        with contextlib.redirect_stdout(io.StringIO()):
            ok = mavgen.mavgen(opts, [str(xml)])
    if not ok:
        raise RuntimeError(f"mavgen failed to generate {language} bindings from {XML_PATH.name}")


def generate_python(output_py: Path) -> Path:
    """Generate the Python dialect module from the XML into `output_py` (atomic write)."""
    output_py.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=output_py.parent) as tmp:
        # the generator names the dialect after the output file: keep it "envid"
        staged = Path(tmp) / "envid.py"
        _run_mavgen("Python3", staged)
        # several processes may generate at once: the rename makes the result all-or-nothing
        os.replace(staged, output_py)
    return output_py


def generate_c(output_dir: Path) -> Path:
    """Generate the C headers (MAVLink 2) into `output_dir`; returns the folder of `envid/mavlink.h`."""
    _run_mavgen("C", output_dir)
    return output_dir / "envid"


def cache_dir() -> Path:
    if os.environ.get("ENVID_CACHE_DIR"):
        return Path(os.environ["ENVID_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "envid"


def generated_path() -> Path:
    """Where the Python bindings of the current XML live (they may not exist yet)."""
    return cache_dir() / "mavlink" / xml_hash()[:16] / "envid.py"


def compile_generated(path: Path) -> None:
    """Compile the generated module at `path` to its bytecode file beside it, unless one newer
    than the source is there.

    The import reads a valid bytecode file even where the environment turns writing them off
    (PYTHONDONTWRITEBYTECODE), and the generated module is 1.8 MB of source: compiling it is
    half a second of every start of an agent or an emulator on a desktop core. A cache folder
    that cannot be written only costs that time.
    """
    compiled = Path(importlib.util.cache_from_source(str(path)))
    if compiled.exists() and compiled.stat().st_mtime >= path.stat().st_mtime:
        return  # compiled after the source was written
    with contextlib.suppress(OSError, py_compile.PyCompileError):  # the import then compiles, or says why not
        py_compile.compile(str(path), cfile=str(compiled), doraise=True,
                           invalidation_mode=py_compile.PycInvalidationMode.TIMESTAMP)


@functools.cache
def dialect() -> ModuleType:
    """The generated pymavlink dialect module for envid.xml (generated and compiled on first use)."""
    path = generated_path()
    if not path.exists():
        generate_python(path)
    compile_generated(path)
    spec = importlib.util.spec_from_file_location(MODULE_NAME, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load the generated bindings {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[MODULE_NAME] = module
    spec.loader.exec_module(module)
    return module


def severity(name: str) -> int:
    """The MAV_SEVERITY value of `name` (EMERGENCY, ALERT, …, INFO, DEBUG), from the generated enum."""
    return int(getattr(dialect(), f"MAV_SEVERITY_{name}"))
