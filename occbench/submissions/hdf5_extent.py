"""How much memory reading one variable-length string attribute of an HDF5 file's root group would take,
found from the file's bytes before HDF5 reads it.

Why: HDF5 stores a variable-length string outside the attribute, in a *global heap collection*, and reads
the whole collection into memory to fetch it (a 200 MB manifest string took 1.1 GB of resident memory in
HDF5 2.0). The attribute itself is 16 bytes, so ``H5Aget_storage_size`` cannot bound the read. This module
walks the root group's object header (following continuation blocks), finds the attribute message by name,
and returns the sequence length recorded in its data and the size of the heap collection it points to.
Anything it cannot bound (shared or dense attribute storage, an unknown message version, an address
outside the file) is reported as unknown; the caller refuses such a manifest.

Layouts, as the HDF5 File Format Specification (version 3) defines them: object header v1 (16-byte prefix,
messages with an 8-byte header, sizes multiples of 8) and v2 (``OHDR``, 1-byte message types,
``OCHK`` continuation blocks); continuation message 0x0010 (offset, length); attribute message 0x000C
versions 1-3; datatype class 9 (variable-length); a variable-length datum
on disk = 4-byte sequence length + global heap ID (collection address, 4-byte object index); global heap
collection = ``GCOL``, version 1, 3 reserved bytes, collection size. All integers little-endian.
Pure Python over ``os.pread``; reads at most :data:`MAX_HEADER_BYTES` of header.

The same walk bounds every object's metadata before HDF5 loads it (:func:`read_layout`,
:func:`object_problems`): link names live in a group's local heap (symbol-table groups: message 0x0011,
``HEAP``: data segment size) or fractal heap (dense links, message 0x0002; dense attributes, 0x0015;
``FRHP``: managed space and huge objects), and HDF5 loads a whole local heap, or a whole huge heap object,
to read one name: a 52 MB file with one 50 MB group name took 600-700 MB of resident memory to list.
Superblock versions 0-3 (``\x89HDF\r\n\x1a\n`` at 0, 512, 1024, ...) give the offset and length sizes and
the root object header's address.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass

#: most object-header bytes read (prefix, messages and continuation blocks together); a root group's header
#: is usually under 1 KiB
MAX_HEADER_BYTES = 16 << 20
#: most continuation blocks followed
MAX_CONTINUATIONS = 1024

#: most bytes of one object's header outside the root (a dataset's header is ~1 KiB)
MAX_OBJECT_HEADER_BYTES = 4 << 20
#: most bytes of one group's name storage (local heap data segment, or fractal heap managed + huge space),
#: and of one object's dense attribute storage: 100,000 names of 80 bytes
MAX_NAME_HEAP_BYTES = 8 << 20

_MSG_LINK_INFO = 0x0002
_MSG_CONTINUATION = 0x0010
_MSG_SYMBOL_TABLE = 0x0011
_MSG_ATTRIBUTE = 0x000C
_MSG_ATTRIBUTE_INFO = 0x0015
_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_CLASS_VLEN = 9
_WIDTHS = (2, 4, 8)


class ExtentUnknown(Exception):
    """The layout could not be followed to a bound; the message says where it stopped."""


@dataclass(frozen=True)
class VlenExtent:
    """``length`` = elements (bytes, for a string) in the sequence; ``collection_size`` = bytes of the heap
    collection HDF5 loads to read it."""

    length: int
    collection_size: int


class _Reader:
    def __init__(self, fd: int, file_size: int, base: int, sizeof_addr: int, sizeof_size: int,
                 max_header_bytes: int = MAX_HEADER_BYTES) -> None:
        self.fd, self.file_size, self.base = fd, file_size, base
        self.sizeof_addr, self.sizeof_size = sizeof_addr, sizeof_size
        self.header_bytes, self.max_header_bytes = 0, max_header_bytes

    def read(self, addr: int, n: int, *, header: bool = True) -> bytes:
        """``n`` bytes at base-relative ``addr``, refused when outside the file."""
        start = self.base + addr
        if addr < 0 or n < 0 or start + n > self.file_size:
            raise ExtentUnknown(f"address {addr} + {n} bytes lies outside the file")
        if header:
            self.header_bytes += n
            if self.header_bytes > self.max_header_bytes:
                raise ExtentUnknown(f"object header larger than {self.max_header_bytes} bytes")
        data = os.pread(self.fd, n, start)
        if len(data) != n:
            raise ExtentUnknown("short read")
        return data

    def addr(self, data: bytes, at: int) -> int:
        return int.from_bytes(data[at:at + self.sizeof_addr], "little")

    def size(self, data: bytes, at: int) -> int:
        return int.from_bytes(data[at:at + self.sizeof_size], "little")


def _u(data: bytes, at: int, n: int) -> int:
    if at + n > len(data):
        raise ExtentUnknown("message shorter than its fields")
    return int.from_bytes(data[at:at + n], "little")


Message = tuple[int, int, bytes]  # (type, flags, data)


def _body(block: bytes, at: int, size: int) -> bytes:
    if at + size > len(block):
        raise ExtentUnknown("message runs past its block")
    return block[at:at + size]


def _split_v1(block: bytes) -> Iterator[Message]:
    """Messages of a version-1 header block: 2-byte type, 2-byte size, flags, 3 reserved bytes, data."""
    at = 0
    while at + 8 <= len(block):
        mtype, msize, mflags = _u(block, at, 2), _u(block, at + 2, 2), block[at + 4]
        yield mtype, mflags, _body(block, at + 8, msize)
        at += 8 + msize


def _split_v2(block: bytes, creation_order: bool) -> Iterator[Message]:
    """Messages of a version-2 header block: 1-byte type, 2-byte size, flags, [2-byte creation order], data."""
    at, header_len = 0, 4 + (2 if creation_order else 0)
    while at + header_len <= len(block):
        mtype, msize, mflags = block[at], _u(block, at + 1, 2), block[at + 3]
        yield mtype, mflags, _body(block, at + header_len, msize)
        at += header_len + msize


def _collect(r: _Reader, start: int, length: int, split: Callable[[bytes], Iterator[Message]],
             ochk: bool) -> list[Message]:
    """Every message from the block at ``start`` on, following continuation messages (version 2 blocks after
    the first: ``OCHK`` signature, messages, 4-byte checksum); NIL messages dropped."""
    blocks, out, continuations = [(start, length, False)], [], 0
    while blocks:
        start, length, signed = blocks.pop(0)
        block = r.read(start, length)
        if signed:
            if block[:4] != b"OCHK":
                raise ExtentUnknown("continuation block without its OCHK signature")
            block = block[4:-4]
        for mtype, mflags, data in split(block):
            if mtype == _MSG_CONTINUATION:
                continuations += 1
                if continuations > MAX_CONTINUATIONS:
                    raise ExtentUnknown("too many continuation blocks")
                blocks.append((r.addr(data, 0), r.size(data, r.sizeof_addr), ochk))
            elif mtype != 0:
                out.append((mtype, mflags, data))
    return out


def _messages_v1(r: _Reader, addr: int) -> list[Message]:
    """Messages of a version-1 object header (16-byte prefix; the first block's size at byte 8)."""
    prefix = r.read(addr, 16)
    return _collect(r, addr + 16, _u(prefix, 8, 4), _split_v1, ochk=False)


def _messages_v2(r: _Reader, addr: int) -> list[Message]:
    """Messages of a version-2 (``OHDR``) object header: optional times and attribute-phase fields, then the
    first block's size in 1, 2, 4 or 8 bytes (flags bits 0-1)."""
    head = r.read(addr, 6)
    if head[4] != 2:
        raise ExtentUnknown(f"object header version {head[4]}")
    flags = head[5]
    at = 6 + (16 if flags & 0x20 else 0) + (4 if flags & 0x10 else 0)
    width = 1 << (flags & 0x03)
    first = _u(r.read(addr + at, width), 0, width)
    creation_order = bool(flags & 0x04)
    return _collect(r, addr + at + width, first, lambda block: _split_v2(block, creation_order), ochk=True)


def _attribute_vlen_datum(data: bytes, name: bytes) -> bytes | None:
    """The raw datum of attribute message ``data`` when it is named ``name`` (None for another name);
    refuses shared datatypes / dataspaces and non-variable-length types."""
    version = data[0] if len(data) >= 8 else 0
    if version not in (1, 2, 3):
        raise ExtentUnknown(f"attribute message version {version}")
    name_size, type_size, space_size = _u(data, 2, 2), _u(data, 4, 2), _u(data, 6, 2)
    at = 9 if version == 3 else 8

    def padded(n: int) -> int:
        return (n + 7) // 8 * 8 if version == 1 else n

    found = data[at:at + name_size].rstrip(b"\0")
    if found != name:
        return None
    if version >= 2 and data[1] & 0x03:
        raise ExtentUnknown("shared datatype or dataspace")
    at += padded(name_size)
    dtype = data[at:at + type_size]
    if not dtype or dtype[0] & 0x0F != _CLASS_VLEN:
        raise ExtentUnknown("not a variable-length type")
    at += padded(type_size) + padded(space_size)
    return data[at:]


def root_vlen_attribute_extent(path: str | os.PathLike[str], name: str, *, userblock: int, root_addr: int,
                               sizeof_addr: int, sizeof_size: int) -> VlenExtent | None:
    """:func:`vlen_attribute_extent` of the file at ``path``, its layout given as h5py reports it
    (``userblock_size``, ``h5o.get_info(...).addr``, ``get_create_plist().get_sizes()``)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        layout = FileLayout(userblock, sizeof_addr, sizeof_size, root_addr, file_size=os.fstat(fd).st_size)
        return vlen_attribute_extent(fd, layout, name)
    finally:
        os.close(fd)


def vlen_attribute_extent(fd: int, layout: FileLayout, name: str) -> VlenExtent | None:
    """The extent of the variable-length root-group attribute ``name`` of the open file ``fd`` (superblock
    parsed by :func:`read_layout`); None when the root header has no such message (the caller then refuses:
    it was found by HDF5, so it lives where this walk cannot bound it). Raises :class:`ExtentUnknown`."""
    if layout.sizeof_addr not in _WIDTHS or layout.sizeof_size not in _WIDTHS:
        raise ExtentUnknown(f"offset size {layout.sizeof_addr} / length size {layout.sizeof_size}")
    try:
        return _walk(fd, layout, name)
    except (IndexError, ValueError, OverflowError) as exc:  # a field the checks above did not anticipate
        raise ExtentUnknown(f"malformed object header ({type(exc).__name__})") from None


def _messages(r: _Reader, addr: int) -> list[Message]:
    """Every message of the object header at ``addr``, either version."""
    first = r.read(addr, 4)
    if first == b"OHDR":
        return _messages_v2(r, addr)
    if first[0] == 1:
        return _messages_v1(r, addr)
    raise ExtentUnknown(f"object header version {first[0]}")


def _walk(fd: int, layout: FileLayout, name: str) -> VlenExtent | None:
    """Walk the root group's object header for the attribute message ``name`` (see the module docstring)."""
    r = _Reader(fd, layout.file_size, layout.base, layout.sizeof_addr, layout.sizeof_size)
    sizeof_addr, sizeof_size = layout.sizeof_addr, layout.sizeof_size
    messages = _messages(r, layout.root_addr)
    # every message of that name is bounded (HDF5 reads one; a crafted header could hold two)
    found: list[VlenExtent] = []
    for mtype, mflags, data in messages:
        if mtype != _MSG_ATTRIBUTE or mflags & 0x02:  # a shared message is stored elsewhere: not found here
            continue
        datum = _attribute_vlen_datum(data, name.encode())
        if datum is None:
            continue
        if len(datum) < 4 + sizeof_addr + 4:
            raise ExtentUnknown("variable-length datum shorter than a heap ID")
        length, collection = _u(datum, 0, 4), r.addr(datum, 4)
        if length == 0:
            found.append(VlenExtent(0, 0))
            continue
        gcol = r.read(collection, 8 + sizeof_size, header=False)
        if gcol[:4] != b"GCOL" or gcol[4] != 1:
            raise ExtentUnknown("heap ID does not point at a global heap collection")
        found.append(VlenExtent(length, r.size(gcol, 8)))
    if not found:
        return None
    return VlenExtent(max(e.length for e in found), max(e.collection_size for e in found))


@dataclass(frozen=True)
class FileLayout:
    """What the superblock says: ``base`` (absolute offset every address is relative to), the widths of
    offsets and lengths, and the root group's object header address."""

    base: int
    sizeof_addr: int
    sizeof_size: int
    root_addr: int
    #: the superblock extension's object header (versions 2-3), which HDF5 reads at open; None if absent
    extension_addr: int | None = None
    #: the file's size when the superblock was read: no address beyond it is followed
    file_size: int = 0


def read_layout(fd: int) -> FileLayout:
    """Parse the superblock (versions 0-3), found at 0 or a power of two from 512 on."""
    file_size = os.fstat(fd).st_size
    at = 0
    while at + 48 <= file_size:
        if os.pread(fd, 8, at) == _SIGNATURE:
            break
        at = 512 if at == 0 else at * 2
    else:
        raise ExtentUnknown("no HDF5 superblock found")
    head = os.pread(fd, 128, at)
    version = head[8]
    if version in (0, 1):
        sizeof_addr, sizeof_size, fixed = head[13], head[14], 24 if version == 0 else 28
        fields = fixed, fixed + 5 * sizeof_addr  # base address; the root symbol table entry's header address
    elif version in (2, 3):
        sizeof_addr, sizeof_size = head[9], head[10]
        fields = 12, 12 + 3 * sizeof_addr
    else:
        raise ExtentUnknown(f"superblock version {version}")
    if sizeof_addr not in _WIDTHS or sizeof_size not in _WIDTHS:
        raise ExtentUnknown(f"offset size {sizeof_addr} / length size {sizeof_size}")
    base = _u(head, fields[0], sizeof_addr)
    if base != at:
        raise ExtentUnknown(f"base address {base} is not the superblock's offset {at}")
    extension = _u(head, 12 + sizeof_addr, sizeof_addr) if version >= 2 else None
    if extension == (1 << (8 * sizeof_addr)) - 1:
        extension = None
    return FileLayout(base, sizeof_addr, sizeof_size, _u(head, fields[1], sizeof_addr), extension, file_size)


def _defined(r: _Reader, addr: int) -> bool:
    return addr != (1 << (8 * r.sizeof_addr)) - 1


def _fractal_heap_bytes(r: _Reader, addr: int) -> int:
    """Managed space (the larger of its two counters) plus huge objects of the fractal heap at ``addr``
    (``FRHP`` version 0; HDF5 File Format Specification III.G)."""
    o, s = r.sizeof_addr, r.sizeof_size
    head = r.read(addr, 14 + 8 * s + 2 * o, header=False)
    if head[:4] != b"FRHP" or head[4] != 0:
        raise ExtentUnknown("dense storage does not point at a fractal heap")
    managed = max(r.size(head, 14 + 2 * s + 2 * o), r.size(head, 14 + 3 * s + 2 * o))
    huge = r.size(head, 14 + 6 * s + 2 * o)
    return managed + huge


def object_problems(fd: int, layout: FileLayout, addr: int, where: str, *,
                    max_header_bytes: int = MAX_OBJECT_HEADER_BYTES) -> list[str]:
    """Problems with the metadata HDF5 would load to open the object at ``addr`` and list its links and
    attributes: its header over ``max_header_bytes``, or name / dense-attribute storage over
    :data:`MAX_NAME_HEAP_BYTES` (one line each, naming ``where``). A layout the walk cannot follow is a
    problem too: a referee reads only what it can bound."""
    r = _Reader(fd, layout.file_size, layout.base, layout.sizeof_addr, layout.sizeof_size, max_header_bytes)
    o = layout.sizeof_addr
    try:
        messages = _messages(r, addr)
        problems = []
        for mtype, _flags, data in messages:
            if mtype == _MSG_SYMBOL_TABLE:
                heap = r.read(r.addr(data, o), 8 + 2 * layout.sizeof_size + o, header=False)
                if heap[:4] != b"HEAP":
                    raise ExtentUnknown("symbol table does not point at a local heap")
                size, what = r.size(heap, 8), "link names (local heap)"
            elif mtype in (_MSG_LINK_INFO, _MSG_ATTRIBUTE_INFO):
                wide = (8 if mtype == _MSG_LINK_INFO else 2) if data[1] & 0x01 else 0
                heap_addr = r.addr(data, 2 + wide)
                if not _defined(r, heap_addr):
                    continue
                size = _fractal_heap_bytes(r, heap_addr)
                what = "link names (dense storage)" if mtype == _MSG_LINK_INFO else "dense attribute storage"
            else:
                continue
            if size > MAX_NAME_HEAP_BYTES:
                problems.append(f"{where}: {size} bytes of {what}, more than the {MAX_NAME_HEAP_BYTES} a "
                                "submission's names and attributes need")
        return problems
    except (ExtentUnknown, IndexError, ValueError, OverflowError) as exc:
        reason = str(exc) if isinstance(exc, ExtentUnknown) else f"malformed ({type(exc).__name__})"
        return [f"{where}: HDF5 metadata that cannot be bounded before it is read ({reason})"]
