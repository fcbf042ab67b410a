"""Read the facts the builder checks from a shared library or an object file, any host.

``inspect(path) -> Binary``: the file's format (``elf``, ``pe``, ``macho``; a universal Mach-O gives one
:class:`Slice` per architecture), and per slice its architecture, kind (``shared`` or ``object``), the
exported (global, defined) symbols, the libraries it loads, and the writable data symbols of an object
file. PE and Mach-O are parsed here in Python (the export and import directories of a PE32+ file, the
symbol table of a COFF object, the load commands and nlist symbol table of a Mach-O file), so a Linux
machine without the LLVM tools checks what a cross compiler made; ELF goes through binutils (``nm -D``,
``objdump -p``, ``objdump -t``), which every machine that compiles the linux64 binary has.

``fat_macho(slices, out)`` joins thin Mach-O files into one universal file (what ``lipo -create`` does):
FMI 2.0 names one macOS folder, ``darwin64``, so its one binary carries both x86_64 and arm64.
"""
from __future__ import annotations

import dataclasses
import shutil
import struct
import subprocess
from pathlib import Path


class FormatError(ValueError):
    """The file is not what its header says, or not a format read here."""


@dataclasses.dataclass
class Slice:
    arch: str                                  # x86_64 | arm64 | ...
    kind: str                                  # shared | object | other
    exports: list[str]                         # global defined symbols (Mach-O: without the leading _)
    libraries: list[str]                       # the libraries it loads (DT_NEEDED, PE imports, LC_LOAD_DYLIB)
    writable: list[str]                        # object files: data symbols in writable sections
    signed: bool | None = None                 # Mach-O: has LC_CODE_SIGNATURE
    min_os: str | None = None                  # Mach-O: LC_BUILD_VERSION minos


@dataclasses.dataclass
class Binary:
    path: Path
    format: str                                # elf | pe | coff | macho
    slices: list[Slice]

    @property
    def arches(self) -> list[str]:
        return [s.arch for s in self.slices]


def inspect(path) -> Binary:
    path = Path(path)
    data = path.read_bytes()
    if data[:4] == b"\x7fELF":
        return Binary(path, "elf", [_elf(path, data)])
    if data[:2] == b"MZ":
        return Binary(path, "pe", [_pe(data)])
    if data[:2] == b"\x64\x86" or data[:2] == b"\x64\xaa":   # COFF object: x86_64 / arm64 machine
        return Binary(path, "coff", [_coff_object(data)])
    if data[:4] == b"\xca\xfe\xba\xbe":
        n, = struct.unpack_from(">I", data, 4)
        slices = []
        for i in range(n):
            _, _, off, size, _ = struct.unpack_from(">iiIII", data, 8 + 20 * i)
            slices.append(_macho(data[off:off + size]))
        return Binary(path, "macho", slices)
    if data[:4] == b"\xcf\xfa\xed\xfe":
        return Binary(path, "macho", [_macho(data)])
    raise FormatError(f"{path.name}: not an ELF, PE, COFF or 64-bit Mach-O file")


# ------------------------------------------------------------------ ELF (binutils)

_ELF_MACHINES = {62: "x86_64", 183: "arm64"}


def writable_objects(obj) -> list[str]:
    """Data objects of an object file (ELF, COFF or Mach-O) in writable sections (.data, .bss, COMMON;
    Mach-O __DATA,__data/__bss/__common). Const tables of pointers (ELF .data.rel.ro, Mach-O
    __DATA,__const) are read-only after relocation and allowed. ELF needs objdump (else nothing is
    checked); COFF and Mach-O are parsed here. The builder's check of every object it compiles, and the C
    export's (export_c.check_objects)."""
    return [s for sl in inspect(obj).slices for s in sl.writable]


def _run(cmd) -> str:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        raise FormatError(f"{' '.join(map(str, cmd))} failed: {r.stderr.strip()}")
    return r.stdout


def _elf(path: Path, data: bytes) -> Slice:
    if data[4] != 2:
        raise FormatError(f"{path.name}: not a 64-bit ELF file")
    e_type, e_machine = struct.unpack_from("<HH", data, 16)
    arch = _ELF_MACHINES.get(e_machine, f"machine-{e_machine}")
    kind = {1: "object", 3: "shared"}.get(e_type, "other")
    exports, libraries, writable = [], [], []
    if kind == "shared":
        if shutil.which("nm"):
            out = _run(["nm", "-D", "--defined-only", path])
            exports = [ln.split()[-1] for ln in out.splitlines() if ln.strip()]
        if shutil.which("objdump"):
            libraries = [ln.split()[1] for ln in _run(["objdump", "-p", path]).splitlines()
                         if ln.strip().startswith("NEEDED")]
    elif kind == "object" and shutil.which("objdump"):
        writable = _elf_writable(path)
    return Slice(arch, kind, exports, libraries, writable)


def _elf_writable(obj: Path) -> list[str]:
    """Data objects in .data, .bss or COMMON (.data.rel.ro, read-only after relocation, is allowed)."""
    bad = []
    for line in _run(["objdump", "-t", obj]).splitlines():
        parts = line.split()
        if len(parts) < 5 or "O" not in parts[1:-3]:
            continue
        section = next((p for p in parts if p.startswith(".") or p == "*COM*"), "")
        if section == "*COM*" or section.startswith(".bss") or (
                section.startswith(".data") and not section.startswith(".data.rel.ro")):
            bad.append(f"{parts[-1]} ({section})")
    return bad


# ------------------------------------------------------------------ PE / COFF

_COFF_MACHINES = {0x8664: "x86_64", 0xAA64: "arm64", 0x14C: "i386"}
_SCN_MEM_WRITE = 0x80000000


def _cstr(data: bytes, off: int) -> str:
    end = data.index(b"\0", off)
    return data[off:end].decode("latin-1")


def _coff_sections(data: bytes, off: int, n: int) -> list[tuple]:
    """(name, virtual size, virtual address, raw size, raw pointer, characteristics) of each section."""
    out = []
    for i in range(n):
        name, vsize, va, rsize, rptr = struct.unpack_from("<8sIIII", data, off + 40 * i)
        chars, = struct.unpack_from("<I", data, off + 40 * i + 36)
        out.append((name.rstrip(b"\0").decode("latin-1"), vsize, va, rsize, rptr, chars))
    return out


def _pe(data: bytes) -> Slice:
    pe, = struct.unpack_from("<I", data, 0x3C)
    if data[pe:pe + 4] != b"PE\0\0":
        raise FormatError("MZ file without a PE header")
    machine, nsec, _, _, _, opt_size, chars = struct.unpack_from("<HHIIIHH", data, pe + 4)
    opt = pe + 24
    magic, = struct.unpack_from("<H", data, opt)
    if magic != 0x20B:
        raise FormatError("not a PE32+ (64-bit) file")
    ndirs, = struct.unpack_from("<I", data, opt + 108)
    dirs = [struct.unpack_from("<II", data, opt + 112 + 8 * i) for i in range(ndirs)]
    sections = _coff_sections(data, opt + opt_size, nsec)

    def at(rva: int) -> int:
        for _, vsize, va, rsize, rptr, _ in sections:
            if va <= rva < va + max(vsize, rsize):
                return rptr + rva - va
        raise FormatError(f"RVA {rva:#x} outside every section")

    exports = []
    if ndirs > 0 and dirs[0][0]:
        e = at(dirs[0][0])
        _, _, _, _, _, _, nfun, nnames, _, names, _ = struct.unpack_from("<IIHHIIIIIII", data, e)
        exports = [_cstr(data, at(struct.unpack_from("<I", data, at(names) + 4 * i)[0])) for i in range(nnames)]
        exports += [f"#ordinal-only-{i}" for i in range(nfun - nnames)]
    libraries = []
    for d in (1, 13):                          # the import table and the delay-load import table
        if ndirs > d and dirs[d][0]:
            i = at(dirs[d][0])
            size = 20 if d == 1 else 32
            name_at = 12 if d == 1 else 4
            while any(data[i:i + size]):
                libraries.append(_cstr(data, at(struct.unpack_from("<I", data, i + name_at)[0])))
                i += size
    kind = "shared" if chars & 0x2000 else "other"        # IMAGE_FILE_DLL
    return Slice(_COFF_MACHINES.get(machine, f"machine-{machine:#x}"), kind, exports, libraries, [])


def _coff_object(data: bytes) -> Slice:
    machine, nsec, _, symptr, nsym, opt_size, _ = struct.unpack_from("<HHIIIHH", data, 0)
    sections = _coff_sections(data, 20 + opt_size, nsec)
    strtab = symptr + 18 * nsym
    writable, exports = [], []
    i = 0
    while i < nsym:
        off = symptr + 18 * i
        raw, value, secnum, _, storage, naux = struct.unpack_from("<8sIhHBB", data, off)
        if raw[:4] == b"\0\0\0\0":
            name = _cstr(data, strtab + struct.unpack_from("<I", raw, 4)[0])
        else:
            name = raw.rstrip(b"\0").decode("latin-1")
        if storage == 2 and secnum > 0:                                  # EXTERNAL, defined
            exports.append(name)
        if storage in (2, 3) and secnum > 0 and not name.startswith("."):
            sname, *_, chars = sections[secnum - 1]
            if chars & _SCN_MEM_WRITE and name != sname:
                writable.append(f"{name} ({sname})")
        elif storage == 2 and secnum == 0 and value > 0:                 # COMMON
            writable.append(f"{name} (COMMON)")
        i += 1 + naux
    return Slice(_COFF_MACHINES.get(machine, f"machine-{machine:#x}"), "object", exports, [], writable)


# ------------------------------------------------------------------ Mach-O

_MACHO_CPUS = {0x01000007: "x86_64", 0x0100000C: "arm64"}
_LC_SEGMENT_64, _LC_SYMTAB, _LC_CODE_SIGNATURE, _LC_BUILD_VERSION = 0x19, 0x2, 0x1D, 0x32
_LC_DYLIBS = {0xC, 0x80000018, 0x8000001F, 0x20, 0x80000023}   # load, weak, reexport, lazy, upward
_WRITABLE_SECTIONS = {"__data", "__bss", "__common", "__thread_data", "__thread_bss", "__thread_vars"}


def _macho(data: bytes) -> Slice:
    magic, cpu, _, filetype, ncmds, _, _, _ = struct.unpack_from("<IiiIIIII", data, 0)
    if magic != 0xFEEDFACF:
        raise FormatError("not a 64-bit little-endian Mach-O slice")
    kind = {1: "object", 6: "shared"}.get(filetype, "other")
    off, sections, libraries, signed, min_os, symtab = 32, [], [], False, None, None
    for _ in range(ncmds):
        cmd, size = struct.unpack_from("<II", data, off)
        if cmd == _LC_SEGMENT_64:
            nsects, = struct.unpack_from("<I", data, off + 64)
            for k in range(nsects):
                s = off + 72 + 80 * k
                sect, seg = (data[s:s + 16].rstrip(b"\0").decode(), data[s + 16:s + 32].rstrip(b"\0").decode())
                flags, = struct.unpack_from("<I", data, s + 64)
                sections.append((seg, sect, flags))
        elif cmd == _LC_SYMTAB:
            symtab = struct.unpack_from("<IIII", data, off + 8)
        elif cmd in _LC_DYLIBS:
            name_off, = struct.unpack_from("<I", data, off + 8)
            libraries.append(_cstr(data, off + name_off))
        elif cmd == _LC_CODE_SIGNATURE:
            signed = True
        elif cmd == _LC_BUILD_VERSION:
            v, = struct.unpack_from("<I", data, off + 12)
            min_os = f"{v >> 16}.{(v >> 8) & 0xFF}"
        off += size
    exports, writable = [], []
    if symtab:
        symoff, nsyms, stroff, _ = symtab
        for k in range(nsyms):
            strx, ntype, nsect, _, value = struct.unpack_from("<IBBHQ", data, symoff + 16 * k)
            if ntype & 0xE0:                                       # a debugging (stab) entry
                continue
            name = _cstr(data, stroff + strx)
            typ, ext, pext = ntype & 0x0E, ntype & 0x01, ntype & 0x10
            if ext and not pext and typ in (0x0E, 0x02):            # N_SECT or N_ABS, exported
                exports.append(name[1:] if name.startswith("_") else name)
            if kind != "object":
                continue
            if typ == 0x0E and 0 < nsect <= len(sections):
                seg, sect, flags = sections[nsect - 1]
                zerofill = (flags & 0xFF) in (0x1, 0xC, 0x12)
                if (sect in _WRITABLE_SECTIONS or zerofill) and not name.startswith(("l", "L")):
                    writable.append(f"{name} ({seg},{sect})")
            elif typ == 0 and ext and value > 0:                   # a common symbol
                writable.append(f"{name} (common)")
    return Slice(_MACHO_CPUS.get(cpu, f"cpu-{cpu:#x}"), kind, exports, libraries, writable,
                 signed=signed, min_os=min_os)


def fat_macho(slices, out) -> Path:
    """Write the universal Mach-O ``out`` of the thin 64-bit Mach-O files ``slices`` (like lipo -create)."""
    out = Path(out)
    blobs = [Path(s).read_bytes() for s in slices]
    align = 14                                  # 16 KiB: the arm64 page size, enough for x86_64 too
    header = struct.pack(">II", 0xCAFEBABE, len(blobs))
    entries, body, offset = b"", b"", 4096
    for blob in blobs:
        magic, cpu, sub = struct.unpack_from("<IiI", blob, 0)
        if magic != 0xFEEDFACF:
            raise FormatError("fat_macho: a slice is not a thin 64-bit Mach-O file")
        offset = -(-offset // (1 << align)) * (1 << align)
        entries += struct.pack(">iiIII", cpu, sub & 0x00FFFFFF, offset, len(blob), align)
        body += b"\0" * (offset - 4096 - len(body)) + blob
        offset += len(blob)
    head = header + entries
    out.write_bytes(head + b"\0" * (4096 - len(head)) + body)
    return out


__all__ = ["inspect", "writable_objects", "fat_macho", "Binary", "Slice", "FormatError"]
