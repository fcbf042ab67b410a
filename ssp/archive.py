"""Untrusted archives: an ``.ssp`` and the FMUs inside it are vetted before anything is written.

An SSP archive is something users download and exchange, so nothing in it may decide where a
file goes. :func:`vet` checks every member of a zip (and :func:`vet_fmu` every member of an FMU
inside it) before a byte is extracted, and refuses, with one line naming the archive and member:

* absolute names (``/x``, ``C:x``, ``\\\\server\\x``), backslashes, ``..`` or empty path parts,
  NUL or control characters;
* symbolic links (and any entry that is not a plain file or folder), encrypted entries;
* two members that would land on the same file (the same name twice, names that differ only in
  case or Unicode normalisation, as on Windows and macOS disks, or a file that is also a folder);
* more than ``MAX_MEMBERS`` members, a member above ``MAX_MEMBER_BYTES`` or a total above
  ``MAX_TOTAL_BYTES`` uncompressed (the sizes in the zip directory; :func:`read` and
  :func:`extract` also stop reading at those sizes whatever the directory says);
* an XML document of the archive with a DOCTYPE (SSP and FMI documents have none; entities are
  the way to make a small file expand or read local files).

:func:`extract` writes a vetted zip below a folder, each file created new (``O_EXCL``; a
folder already there is refused), and checks that every path it writes resolves inside the
folder. Component names are checked by :func:`check_component_name`: they name result
columns (``component.variable``) and messages, never files.
"""
from __future__ import annotations

import io
import os
import re
import stat
import unicodedata
import zipfile
from pathlib import Path, PurePosixPath

from .sspxml import SSPError

MAX_MEMBERS = 10_000
MAX_MEMBER_BYTES = 64 * 2 ** 20          # 64 MiB uncompressed, one member (an FMU binary is < 10 MiB)
MAX_TOTAL_BYTES = 256 * 2 ** 20          # 256 MiB uncompressed, all members of one archive
_CHUNK = 2 ** 20
MAX_NAME_BYTES = 1024                    # one member name (UTF-8), every part at most MAX_PART_BYTES
MAX_PART_BYTES = 255                     # a file name on the usual file systems (NAME_MAX)
MAX_NAME_CHARS = 100                     # a component or scenario name
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*\Z")
_DRIVE = re.compile(r"[A-Za-z]:")
_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
NAME_RULE = (f"letters, digits, '_' and '-', starting with a letter or '_', at most {MAX_NAME_CHARS} "
             f"characters")


def is_safe_name(name) -> bool:
    """The one rule of names that become file names or column prefixes (components, scenarios): ``NAME_RULE``.
    Such a name has no path separator, no '.', no control character, so it can never leave its folder."""
    return isinstance(name, str) and len(name) <= MAX_NAME_CHARS and _NAME.match(name) is not None


def check_component_name(name, where: str) -> str:
    """A component name: ``is_safe_name``."""
    if not is_safe_name(name):
        raise SSPError(f"{where}: component name {name!r} is not allowed: use {NAME_RULE}; it names the "
                       f"result columns 'component.variable'")
    return name


def check_model_identifier(mid, label: str) -> str:
    """An FMU's modelIdentifier as FMI 2.0 requires it (a C identifier: it prefixes the C functions and names
    the binary ``binaries/<platform>/<modelIdentifier>.so``): no '/', '\\', '..', NUL or absolute path can make
    an importer load a library outside the FMU's own folder."""
    if not isinstance(mid, str) or len(mid) > MAX_NAME_CHARS or not _C_IDENTIFIER.match(mid):
        raise SSPError(f"{label}: modelIdentifier {mid!r} is not a C identifier (letters, digits and '_', at most "
                       f"{MAX_NAME_CHARS} characters, as FMI 2.0 requires); refused before any library is loaded")
    return mid


def _check_name(name: str, label: str) -> str:
    """The member name as a relative POSIX path (folders end in '/'), or SSPError."""
    bad = None
    if not name:
        bad = "an empty name"
    elif any(ord(ch) < 32 or ord(ch) == 127 for ch in name):
        bad = "a control character in its name"
    elif "\\" in name:
        bad = "a backslash in its name (not a zip path separator)"
    elif name.startswith("/") or _DRIVE.match(name):
        bad = "an absolute path"
    elif len(name.encode("utf-8", "surrogatepass")) > MAX_NAME_BYTES or any(
            len(p.encode("utf-8", "surrogatepass")) > MAX_PART_BYTES for p in name.split("/")):
        bad = f"an over-long name (more than {MAX_NAME_BYTES} bytes, or a part of more than {MAX_PART_BYTES})"
    else:
        parts = name.rstrip("/").split("/")
        if any(p in ("", ".", "..") for p in parts):
            bad = "an empty, '.' or '..' path part"
    if bad:
        raise SSPError(f"{label}: member {name!r} has {bad}; refused (nothing was extracted)")
    return name


def _key(name: str) -> str:
    """Where the member lands on a case-insensitive, normalising file system."""
    return unicodedata.normalize("NFC", name.rstrip("/")).casefold()


def vet(z: zipfile.ZipFile, label: str) -> list[zipfile.ZipInfo]:
    """Every member of ``z`` checked (see the module docstring); returns the members."""
    infos = z.infolist()
    if len(infos) > MAX_MEMBERS:
        raise SSPError(f"{label}: {len(infos)} members, more than {MAX_MEMBERS}; refused")
    seen: dict[str, str] = {}
    files, dirs = set(), set()
    total = 0
    for info in infos:
        name = _check_name(info.filename, label)
        mode = (info.external_attr >> 16) & 0xFFFF
        kind = stat.S_IFMT(mode)
        if info.create_system == 3 and kind not in (0, stat.S_IFREG, stat.S_IFDIR):
            what = "a symbolic link" if kind == stat.S_IFLNK else f"a special file (mode {oct(mode)})"
            raise SSPError(f"{label}: member {name!r} is {what}; refused (nothing was extracted)")
        if info.flag_bits & 0x1:
            raise SSPError(f"{label}: member {name!r} is encrypted; refused")
        key = _key(name)
        if key in seen:
            raise SSPError(f"{label}: members {seen[key]!r} and {name!r} would be the same file on disk; refused")
        seen[key] = name
        (dirs if info.is_dir() else files).add(key)
        if info.file_size > MAX_MEMBER_BYTES:
            raise SSPError(f"{label}: member {name!r} is {info.file_size:,} bytes uncompressed, more than "
                           f"{MAX_MEMBER_BYTES:,}; refused")
        total += info.file_size
        if total > MAX_TOTAL_BYTES:
            raise SSPError(f"{label}: members of more than {MAX_TOTAL_BYTES:,} bytes uncompressed in all; refused")
    for key in files:
        parents = PurePosixPath(key).parents
        clash = next((str(p) for p in parents if str(p) in files), None)
        if clash is not None:
            raise SSPError(f"{label}: {seen[clash]!r} is a file and also a folder of {seen[key]!r}; refused")
    return infos


def read(z: zipfile.ZipFile, info: zipfile.ZipInfo | str, label: str, limit: int = MAX_MEMBER_BYTES) -> bytes:
    """The bytes of one member, reading at most ``limit`` bytes whatever its header says."""
    if isinstance(info, str):
        info = z.getinfo(info)
    out = io.BytesIO()
    try:
        with z.open(info) as f:
            while True:
                chunk = f.read(_CHUNK)
                if not chunk:
                    break
                if out.tell() + len(chunk) > limit:
                    raise SSPError(f"{label}: member {info.filename!r} expands beyond {limit:,} bytes; refused")
                out.write(chunk)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, EOFError, OSError) as e:
        raise SSPError(f"{label}: member {info.filename!r} cannot be read: {e}") from None
    return out.getvalue()


def no_doctype(data: bytes, label: str) -> None:
    """Refuse an XML document with a DOCTYPE (internal or external DTD, entities)."""
    if b"<!DOCTYPE" in data or b"<!ENTITY" in data:
        raise SSPError(f"{label}: has a DOCTYPE/ENTITY declaration; SSP and FMI documents have none (refused)")
    from lxml import etree
    try:
        parser = etree.XMLParser(resolve_entities=False, load_dtd=False, no_network=True, huge_tree=False)
        doc = etree.parse(io.BytesIO(data), parser)
    except etree.XMLSyntaxError as e:
        raise SSPError(f"{label}: not well-formed XML: {e}") from None
    if doc.docinfo.doctype or doc.docinfo.internalDTD is not None:
        raise SSPError(f"{label}: has a DOCTYPE declaration; SSP and FMI documents have none (refused)")


def open_zip(data_or_path, label: str) -> zipfile.ZipFile:
    """A zipfile on bytes or a path, SSPError when it is not one."""
    try:
        src = io.BytesIO(data_or_path) if isinstance(data_or_path, (bytes, bytearray)) else data_or_path
        return zipfile.ZipFile(src)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError) as e:
        raise SSPError(f"{label}: not a readable zip archive: {e}") from None


def vet_fmu(data: bytes, label: str) -> zipfile.ZipFile:
    """An FMU (bytes) vetted as an archive, with a modelDescription.xml without DOCTYPE; the open zip."""
    z = open_zip(data, label)
    infos = vet(z, label)
    if "modelDescription.xml" not in {i.filename for i in infos}:
        z.close()
        raise SSPError(f"{label}: no modelDescription.xml at the root: not an FMU")
    no_doctype(read(z, "modelDescription.xml", label), f"{label}/modelDescription.xml")
    return z


def extract(z: zipfile.ZipFile, dest, label: str, keep=None) -> Path:
    """Extract the vetted zip ``z`` below the new folder ``dest`` (created; must not exist); with ``keep``
    (member name -> bool) only the members it keeps (every member is vetted all the same)."""
    infos = vet(z, label)
    if keep is not None:
        infos = [i for i in infos if keep(i.filename)]
    dest = Path(dest)
    dest.mkdir(parents=False, exist_ok=False)
    root = dest.resolve()
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_BINARY", 0)
    for info in infos:
        try:
            _extract_one(z, info, dest, root, flags, label)
        except OSError as e:      # a disk full, a name the file system refuses: one line, never a traceback
            raise SSPError(f"{label}: member {info.filename!r} cannot be extracted: {e.strerror or e}") from None
    return dest


def _extract_one(z, info, dest: Path, root: Path, flags: int, label: str) -> None:
    target = dest.joinpath(*info.filename.rstrip("/").split("/"))
    if root not in target.resolve().parents:
        raise SSPError(f"{label}: member {info.filename!r} would be written outside {dest}; refused")
    if info.is_dir():
        target.mkdir(parents=True, exist_ok=True)
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    if root not in target.parent.resolve().parents and target.parent.resolve() != root:
        raise SSPError(f"{label}: member {info.filename!r} would be written outside {dest}; refused")
    data = read(z, info, label)
    fd = os.open(target, flags, 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
