"""Validating, sequential walk over the data section of an MCAP file that may be cut short.

A crashed run leaves a file with no summary and no footer, and usually a record torn in half
at the end (or, after a power cut, a tail of zeros). The :class:`Scanner` reads records from
the start, checks each one completely before reporting anything from it (framing against
the file size, field lengths, UTF-8, chunk decompression, uncompressed size and CRC32,
attachment CRC32) and stops cleanly at the first record that fails, recording why and where.
A chunk is therefore either reported whole or not at all.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, BinaryIO, NamedTuple

import zstandard

from ._format import (
    CHUNK_FIXED,
    MAGIC,
    MAGIC_SIZE,
    MESSAGE_FIELDS,
    MESSAGE_FIXED,
    MESSAGE_HEAD,
    MESSAGE_HEAD_SIZE,
    OP_ATTACHMENT,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_SCHEMA,
    OPCODE_NAMES,
    RECORD_HEAD,
    RECORD_HEAD_SIZE,
    U16,
    U32,
    AttachmentRec,
    ChannelRec,
    CorruptRecord,
    HeaderRec,
    MetadataRec,
    SchemaRec,
    parse_attachment,
    parse_channel,
    parse_header,
    parse_metadata,
    parse_schema,
    take_str,
    take_u64,
)

__all__ = [
    "MessageBatch",
    "MessageTuple",
    "NotMcapError",
    "Scanner",
    "SkippedChunk",
    "check_magic",
    "read_batch",
]

# (channel_id, sequence, log_time, publish_time, data)
MessageTuple = tuple[int, int, int, int, bytes]


_MESSAGE_FIELDS_UNPACK = MESSAGE_FIELDS.unpack_from
_INDEX_ENTRY = struct.Struct("<QQ")  # MessageIndex entry: log_time, offset in the chunk's records

# Records a salvage may skip when corrupt but framed: losing one costs only what it holds. Not the Header (what
# the file is) nor DataEnd (where the data section ends).
_SKIPPABLE = frozenset({OP_CHUNK, OP_ATTACHMENT, OP_METADATA, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE})


class NotMcapError(ValueError):
    """The file does not start with the MCAP magic, so it is not an MCAP file at all."""


@dataclass
class SkippedChunk:
    """A record whose framing is intact but whose content is not (CRC mismatch, undecompressable, bad fields).

    Mostly chunks, hence the name; ``kind`` says which record it was (an attachment, a metadata record, ...).
    """

    offset: int  # file offset of the record
    length: int  # whole record, opcode and length prefix included
    reason: str
    counts: dict[int, int]  # channel id -> messages lost, from the MessageIndex records after it (when present)
    kind: str = "Chunk"
    # earliest / latest log time of the lost messages, from those message indexes (None without them)
    start_time: int | None = None
    end_time: int | None = None


def skipped_records(skipped: list[SkippedChunk]) -> list[dict[str, Any]]:
    """The skipped records that are not chunks (attachments, metadata, ...), as the reports list them."""
    return [
        {"offset": c.offset, "bytes": c.length, "kind": c.kind, "reason": c.reason}
        for c in skipped
        if c.kind != "Chunk"
    ]


class MessageBatch(NamedTuple):
    """The messages of one Chunk record, or one Message record found outside any chunk."""

    offset: int  # file offset of the record
    length: int  # whole record, opcode and length prefix included
    chunked: bool
    start_time: int  # earliest log time (the chunk header's claim for chunks)
    end_time: int
    counts: dict[int, int]  # channel id -> messages in this batch
    messages: list[MessageTuple] | None  # None when the scanner does not materialise messages


Event = SchemaRec | ChannelRec | MessageBatch | AttachmentRec | MetadataRec


def check_magic(head: bytes, path: object) -> None:
    """Raise NotMcapError unless ``head`` (the file's first bytes) agrees with the MCAP magic.

    A file shorter than the magic that matches it as far as it goes counts as an MCAP cut
    inside its first bytes, not as a foreign file: that is what a run killed right after
    opening its log leaves behind.
    """
    if head[:MAGIC_SIZE] != MAGIC[: len(head[:MAGIC_SIZE])]:
        raise NotMcapError(f"{path}: not an MCAP file (starts with {head[:MAGIC_SIZE]!r}, expected {MAGIC!r})")


class _Unsupported(Exception):
    """A well-formed record this reader cannot decode (an unavailable compression)."""


class Scanner:
    """Iterate the records of ``f`` (positioned anywhere; it is rewound) in file order.

    ``materialize``: decode message payloads into :attr:`MessageBatch.messages`; otherwise
    only per-channel counts are produced (chunks are still fully validated).
    ``want_channel``: with ``materialize``, keep only messages on channels it accepts.
    ``skip_corrupt_chunks``: a corrupt Chunk (or Attachment, Metadata, Schema, Channel or bare Message)
    whose record length still frames it (the next record starts right after it, or the file ends there) is
    skipped and listed in :attr:`skipped` instead of ending the scan: one flipped bit must not cost
    everything after it (salvage). Readers keep the default, stopping.

    After iteration: :attr:`stop_reason`, :attr:`good_end` (offset just past the last intact
    record), :attr:`reached_end` (a DataEnd or Footer was read, so nothing was lost),
    :attr:`stopped_at_damage` (the scan ended at a damaged record with more of the file after it, rather
    than where a crash cut the file), :attr:`data_crc_ok` and :attr:`header`.
    """

    def __init__(
        self,
        f: BinaryIO,
        size: int,
        *,
        path: object = "<stream>",
        materialize: bool = True,
        want_channel: Callable[[ChannelRec], bool] | None = None,
        skip_corrupt_chunks: bool = False,
    ) -> None:
        self._f = f
        self._size = size
        self._path = path
        self._materialize = materialize
        self._want_channel = want_channel
        self._wanted: set[int] | None = None if want_channel is None else set()
        self._dctx = zstandard.ZstdDecompressor()
        self.stop_reason = ""
        self.good_end = 0
        self.reached_end = False
        self.stopped_at_damage = False
        self.data_crc_ok: bool | None = None
        self.header: HeaderRec | None = None
        self._skip_corrupt_chunks = skip_corrupt_chunks
        self.skipped: list[SkippedChunk] = []
        self._index_at = -1  # where the next MessageIndex of the last skipped chunk would start

    def __iter__(self) -> Iterator[Event]:
        f = self._f
        size = self._size
        f.seek(0)
        head = f.read(MAGIC_SIZE)
        check_magic(head, self._path)
        if len(head) < MAGIC_SIZE:
            self.good_end = 0
            self.stop_reason = f"file ends inside the leading magic ({len(head)} of {MAGIC_SIZE} bytes)"
            return
        crc = zlib.crc32(head)
        pos = MAGIC_SIZE
        self.good_end = pos
        last = "the leading magic"
        while True:
            remaining = size - pos
            if remaining == 0:
                self.stop_reason = f"file ends after {last} at offset {pos}, before any DataEnd record"
                return
            if remaining < RECORD_HEAD_SIZE:
                self.stop_reason = f"record head torn at offset {pos} ({remaining} of 9 bytes present)"
                return
            rhead = f.read(RECORD_HEAD_SIZE)
            opcode, length = RECORD_HEAD.unpack(rhead)
            name = OPCODE_NAMES.get(opcode, f"opcode 0x{opcode:02x}")
            if opcode == 0:
                zeros = self._zeros_from(pos)
                # A tail of zeros is what a power cut leaves (blocks allocated, never written): the end of the
                # recording. A zero byte with data after it is damage.
                self.stopped_at_damage = not zeros
                what = "zero-filled tail" if zeros else "corrupt record head; the file goes on after it"
                self.stop_reason = f"invalid opcode 0x00 at offset {pos} ({what})"
                return
            if length > remaining - RECORD_HEAD_SIZE:
                self.stop_reason = (
                    f"{name} record at offset {pos} is torn: it needs {length} content bytes, "
                    f"the file has {remaining - RECORD_HEAD_SIZE} left"
                )
                return
            body = f.read(length)
            if len(body) != length:
                self.stop_reason = f"file shrank while reading the {name} record at offset {pos}"
                return
            if pos == MAGIC_SIZE and opcode != OP_HEADER:
                self.stop_reason = f"the first record is {name}, not a Header"
                self.stopped_at_damage = True
                return
            try:
                events = self._record(opcode, body, pos, RECORD_HEAD_SIZE + length)
            except (CorruptRecord, _Unsupported) as exc:
                what = "is corrupt" if isinstance(exc, CorruptRecord) else "cannot be read"
                end = pos + RECORD_HEAD_SIZE + length
                if opcode in _SKIPPABLE and self._skip_corrupt_chunks and self._framed(end):
                    self.skipped.append(SkippedChunk(pos, RECORD_HEAD_SIZE + length, f"{what}: {exc}", {}, name))
                    events = []
                    # only a chunk is followed by message indexes that say what it held
                    self._index_at = end if opcode == OP_CHUNK else -1
                else:
                    self.stop_reason = f"{name} record at offset {pos} {what}: {exc}"
                    self.stopped_at_damage = end < size
                    return
            if opcode == OP_MESSAGE_INDEX and self._index_at == pos:
                # the message indexes a writer puts right after a chunk: what the skipped chunk held
                self._count_lost(body)
                self._index_at = pos + RECORD_HEAD_SIZE + length
            if opcode == OP_DATA_END:
                stored = U32.unpack_from(body, 0)[0] if length >= 4 else 0
                self.data_crc_ok = None if stored == 0 else stored == crc
            crc = zlib.crc32(body, zlib.crc32(rhead, crc))
            pos += RECORD_HEAD_SIZE + length
            self.good_end = pos
            last = f"a {name} record"
            yield from events
            if opcode in (OP_DATA_END, OP_FOOTER):
                # A Footer straight after data means the writer skipped DataEnd; either way the
                # data section is complete.
                self.reached_end = True
                self.stop_reason = f"end of the data section ({name} at offset {pos - RECORD_HEAD_SIZE - length})"
                return

    def _framed(self, end: int) -> bool:
        """Whether a record ending at ``end`` is followed by a record head that looks like one (or by the end).

        What makes it safe to trust a corrupt chunk's length: a flipped length lands mid-record, where a
        known opcode and a length that fits the file are unlikely; then the scan stops as it always did.
        """
        if end == self._size:
            return True
        if self._size - end < RECORD_HEAD_SIZE:
            return False
        here = self._f.tell()
        try:
            self._f.seek(end)
            opcode, length = RECORD_HEAD.unpack(self._f.read(RECORD_HEAD_SIZE))
        finally:
            self._f.seek(here)
        return opcode in OPCODE_NAMES and opcode != OP_HEADER and length <= self._size - end - RECORD_HEAD_SIZE

    def _zeros_from(self, pos: int) -> bool:
        """Whether the file holds nothing but zero bytes from ``pos`` to its end."""
        here = self._f.tell()
        try:
            self._f.seek(pos)
            while block := self._f.read(1 << 20):
                if block.count(0) != len(block):
                    return False
            return True
        finally:
            self._f.seek(here)

    def _count_lost(self, body: bytes) -> None:
        """A MessageIndex right after a skipped chunk: how many messages of which channel the chunk held, and when."""
        if len(body) < 6:
            return
        cid = U16.unpack_from(body, 0)[0]
        n = min(U32.unpack_from(body, 2)[0], len(body) - 6) // 16  # (log_time u64, offset u64) per message
        skip = self.skipped[-1]
        skip.counts[cid] = skip.counts.get(cid, 0) + n
        if n:
            times = [lt for lt, _off in _INDEX_ENTRY.iter_unpack(body[6 : 6 + 16 * n])]
            lo, hi = min(times), max(times)
            skip.start_time = lo if skip.start_time is None else min(skip.start_time, lo)
            skip.end_time = hi if skip.end_time is None else max(skip.end_time, hi)

    # ---------------------------------------------------------------- per record

    def _record(self, opcode: int, body: bytes, offset: int, length: int) -> list[Event]:
        end = len(body)
        if opcode == OP_CHUNK:
            return self._chunk(body, offset, length)
        if opcode == OP_MESSAGE:
            if end < MESSAGE_FIXED:
                raise CorruptRecord(f"message content is {end} bytes, shorter than its 22-byte head")
            cid, seq, lt, pt = _MESSAGE_FIELDS_UNPACK(body, 0)
            msgs: list[MessageTuple] | None = None
            if self._materialize:
                msgs = [] if self._wanted is not None and cid not in self._wanted else [(cid, seq, lt, pt, body[22:])]
            return [MessageBatch(offset, length, False, lt, lt, {cid: 1}, msgs)]
        if opcode == OP_SCHEMA:
            schema = parse_schema(body, 0, end)
            return [] if schema.id == 0 else [schema]  # id 0 is invalid; the spec says ignore it
        if opcode == OP_CHANNEL:
            channel = parse_channel(body, 0, end)
            self._note_channel(channel)
            return [channel]
        if opcode == OP_ATTACHMENT:
            attachment = parse_attachment(body, 0, end, offset, length)
            if attachment.crc_ok is False:
                raise CorruptRecord("attachment CRC32 mismatch")
            return [attachment]
        if opcode == OP_METADATA:
            return [parse_metadata(body, 0, end, offset, length)]
        if opcode == OP_HEADER:
            self.header = parse_header(body, 0, end)
            return []
        if opcode == OP_DATA_END and end < 4:
            raise CorruptRecord("DataEnd content shorter than its CRC field")
        # Message indexes are rebuilt by whoever needs them; unknown opcodes are skipped, as the
        # spec asks of readers.
        return []

    def _note_channel(self, channel: ChannelRec) -> None:
        if self._want_channel is not None and self._wanted is not None and self._want_channel(channel):
            self._wanted.add(channel.id)

    def _chunk(self, body: bytes, offset: int, length: int) -> list[Event]:
        records, start, stop = _chunk_records(body, self._dctx)
        defs: list[Event] = []
        if self._materialize:
            msgs, counts = _walk_full(records, defs, self._wanted, self._note_channel)
        else:
            msgs, counts = None, _walk_counts(records, defs, self._note_channel)
        defs.append(MessageBatch(offset, length, True, start, stop, counts, msgs))
        return defs


# Our writer closes a chunk at 1 MiB of records; foreign writers use a few MiB. Far above both, far below
# what a corrupt size field can claim.
_MAX_CHUNK_RECORDS = 1 << 30


def _chunk_records(body: bytes, dctx: zstandard.ZstdDecompressor) -> tuple[bytes, int, int]:
    """Decompress and verify a Chunk record's content; returns (records, start, end)."""
    end = len(body)
    if end < CHUNK_FIXED.size:
        raise CorruptRecord("chunk content shorter than its fixed fields")
    start, stop, usize, ucrc = CHUNK_FIXED.unpack_from(body, 0)
    compression, pos = take_str(body, CHUNK_FIXED.size, end)
    csize, pos = take_u64(body, pos, end)
    if pos + csize > end:
        raise CorruptRecord("chunk records field runs past the end of the record")
    payload = body[pos : pos + csize]
    if compression == "":
        records = payload
    elif compression == "zstd":
        if usize == 0:
            records = b""
        else:
            # The sizes are the file's word: a flipped bit must not become a terabyte allocation. zstd
            # allocates a frame's own content size when it has one, else max_output_size.
            if usize > _MAX_CHUNK_RECORDS:
                raise CorruptRecord(f"chunk claims {usize} uncompressed bytes (more than {_MAX_CHUNK_RECORDS})")
            try:
                if zstandard.frame_content_size(payload) not in (-1, usize):
                    raise CorruptRecord("zstd frame content size disagrees with the chunk's uncompressed size")
                records = dctx.decompress(payload, max_output_size=usize)
            except zstandard.ZstdError as exc:
                raise CorruptRecord(f"zstd: {exc}") from None
    elif compression == "lz4":
        try:
            import lz4.frame  # optional: only foreign files use lz4
        except ImportError:
            raise _Unsupported("lz4 compression, and the lz4 package is not installed") from None
        try:
            records = lz4.frame.decompress(payload)
        except Exception as exc:  # lz4 raises RuntimeError subclasses of its own
            raise CorruptRecord(f"lz4: {exc}") from None
    else:
        raise _Unsupported(f"unknown compression {compression!r}")
    if len(records) != usize:
        raise CorruptRecord(f"chunk decompressed to {len(records)} bytes, its header says {usize}")
    if ucrc and zlib.crc32(records) != ucrc:
        raise CorruptRecord("chunk CRC32 mismatch")
    return records, start, stop


def _walk_full(
    data: bytes, defs: list[Event], wanted: set[int] | None, note_channel: Callable[[ChannelRec], None]
) -> tuple[list[MessageTuple], dict[int, int]]:
    """Split decompressed chunk records into messages (kept) and schema/channel definitions."""
    msgs: list[MessageTuple] = []
    append = msgs.append
    unpack_msg = MESSAGE_HEAD.unpack_from
    unpack_head = RECORD_HEAD.unpack_from
    n = len(data)
    pos = 0
    while pos < n:
        if data[pos] == OP_MESSAGE:
            if n - pos < MESSAGE_HEAD_SIZE:
                raise CorruptRecord(f"message head torn at chunk offset {pos}")
            _, ln, cid, seq, lt, pt = unpack_msg(data, pos)
            end = pos + RECORD_HEAD_SIZE + ln
            if ln < MESSAGE_FIXED or end > n:
                raise CorruptRecord(f"message at chunk offset {pos} has a bad length {ln}")
            if wanted is None or cid in wanted:
                append((cid, seq, lt, pt, data[pos + MESSAGE_HEAD_SIZE : end]))
            pos = end
            continue
        pos = _inner_other(data, pos, n, unpack_head, defs, note_channel)
    counts: dict[int, int] = {}
    for m in msgs:
        counts[m[0]] = counts.get(m[0], 0) + 1
    return msgs, counts


def _walk_counts(data: bytes, defs: list[Event], note_channel: Callable[[ChannelRec], None]) -> dict[int, int]:
    """Validate the framing of decompressed chunk records; count messages per channel."""
    counts: dict[int, int] = {}
    unpack_head = RECORD_HEAD.unpack_from
    unpack_u16 = U16.unpack_from
    n = len(data)
    pos = 0
    while pos < n:
        if data[pos] == OP_MESSAGE:
            if n - pos < MESSAGE_HEAD_SIZE:
                raise CorruptRecord(f"message head torn at chunk offset {pos}")
            _, ln = unpack_head(data, pos)
            end = pos + RECORD_HEAD_SIZE + ln
            if ln < MESSAGE_FIXED or end > n:
                raise CorruptRecord(f"message at chunk offset {pos} has a bad length {ln}")
            cid = unpack_u16(data, pos + RECORD_HEAD_SIZE)[0]
            counts[cid] = counts.get(cid, 0) + 1
            pos = end
            continue
        pos = _inner_other(data, pos, n, unpack_head, defs, note_channel)
    return counts


def _inner_other(
    data: bytes,
    pos: int,
    n: int,
    unpack_head: Callable[[bytes, int], tuple[int, ...]],
    defs: list[Event],
    note_channel: Callable[[ChannelRec], None],
) -> int:
    """Handle one non-message record inside a chunk; returns the offset after it."""
    if n - pos < RECORD_HEAD_SIZE:
        raise CorruptRecord(f"record head torn at chunk offset {pos}")
    opcode, ln = unpack_head(data, pos)
    body = pos + RECORD_HEAD_SIZE
    end = body + ln
    if end > n:
        raise CorruptRecord(f"record at chunk offset {pos} runs past the end of the chunk")
    if opcode == OP_SCHEMA:
        schema = parse_schema(data, body, end)
        if schema.id != 0:
            defs.append(schema)
    elif opcode == OP_CHANNEL:
        channel = parse_channel(data, body, end)
        note_channel(channel)
        defs.append(channel)
    elif opcode == 0:
        raise CorruptRecord(f"invalid opcode 0x00 at chunk offset {pos}")
    return end


def read_batch(f: BinaryIO, batch: MessageBatch, wanted: set[int] | None) -> list[MessageTuple]:
    """Re-read the messages of a batch found earlier by a Scanner (wanted: channel filter)."""
    f.seek(batch.offset)
    raw = f.read(batch.length)
    if len(raw) != batch.length:
        raise CorruptRecord(f"record at offset {batch.offset} is no longer complete")
    body = raw[RECORD_HEAD_SIZE:]
    if not batch.chunked:
        cid, seq, lt, pt = _MESSAGE_FIELDS_UNPACK(body, 0)
        return [(cid, seq, lt, pt, body[22:])] if wanted is None or cid in wanted else []
    records, _, _ = _chunk_records(body, zstandard.ZstdDecompressor())
    msgs, _ = _walk_full(records, [], wanted, _ignore_channel)
    return msgs


def _ignore_channel(channel: ChannelRec) -> None:
    """Channel hook for re-reads: the channels were already collected on the first pass."""
