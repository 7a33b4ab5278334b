"""Read run logs, finished or not.

A finished file (valid trailing magic and footer, summary CRC32 matching, every summary record
parsing) is read through the stock ``mcap`` reader, which uses the chunk indexes to seek
straight to the chunks that hold the requested topics. Anything else -- a crashed run with no
summary, a file cut at any byte, a tail of zeros -- is read with our own sequential
:class:`~tools.runlog._scan.Scanner`, which stops cleanly at the first torn or corrupt record.

The stock reader is not used on unfinished files because it cannot cope with them: it
reads whatever bytes sit where the footer should be and fails (or, for files shorter than a
footer, raises ``OSError`` from a negative seek), and its sequential fallback gathers every
message before sorting, so one torn chunk at the end means no messages at all.
"""

from __future__ import annotations

import heapq
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from operator import itemgetter
from typing import Any, BinaryIO

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader

from ._format import (
    CHUNK_FIXED,
    FOOTER_CONTENT_SIZE,
    FOOTER_RECORD,
    FOOTER_RECORD_SIZE,
    MAGIC,
    MAGIC_SIZE,
    MESSAGE_HEAD,
    MESSAGE_HEAD_SIZE,
    OP_ATTACHMENT,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_FOOTER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    RECORD_HEAD,
    RECORD_HEAD_SIZE,
    U32,
    U64,
    AttachmentIndexRec,
    AttachmentRec,
    ChannelRec,
    ChunkIndexRec,
    CorruptRecord,
    MetadataIndexRec,
    MetadataRec,
    SchemaRec,
    StatisticsRec,
    parse_attachment,
    parse_attachment_index,
    parse_channel,
    parse_chunk_index,
    parse_metadata,
    parse_metadata_index,
    parse_schema,
    parse_statistics,
)
from ._scan import (
    MessageBatch,
    NotMcapError,
    Scanner,
    _chunk_records,
    _Unsupported,
    check_magic,
    read_batch,
    skipped_records,
)

__all__ = [
    "CorruptLogError",
    "CutBeforeRunRecordError",
    "EmptyLogError",
    "LogHealth",
    "LogSummary",
    "NotMcapError",
    "NotRunLogError",
    "check_log",
    "iter_messages",
    "read_attachments",
    "read_early_attachment",
    "read_metadata",
    "read_run_summary",
    "read_summary",
    "refuse_overwrite",
    "require_run_log",
]

PathLike = str | os.PathLike[str]

# What the stock reader raises on data that does not read back (CRCValidationError is a ValueError; the
# decompressors raise their own types or RuntimeError; a dangling channel or schema id is a KeyError).
_STOCK_READER_ERRORS = (
    McapError,
    ValueError,
    KeyError,
    IndexError,
    EOFError,
    struct.error,
    zstandard.ZstdError,
    RuntimeError,
)


class CorruptLogError(ValueError):
    """A finished file whose index points at records that are not there or do not parse."""


def log_error_text(path: PathLike, exc: BaseException) -> str:
    """The one-line message for a run log that could not be read (replay and review say the same)."""
    if isinstance(exc, FileNotFoundError):
        return f"{path}: no such file"
    if isinstance(exc, NotMcapError):
        return str(exc)  # it names the file and what it starts with
    if isinstance(exc, NotRunLogError):
        return str(exc)
    if isinstance(exc, CorruptLogError):
        text = str(exc).removeprefix(f"{path}: ")  # some name the file already
        return f"{path}: damaged log: {text}"
    # Intact as MCAP, but its records or attachments are not what a fswemu run writes (foreign, edited)
    return f"{path}: not a fswemu run log as recorded ({type(exc).__name__}: {exc})"


@dataclass(frozen=True)
class LogSummary:
    """What a run log holds. For unfinished files everything is counted from the intact part."""

    topics: dict[str, int]  # topic -> message count (every registered topic, even with 0)
    schema_names: list[str]  # in schema id order
    start_time: int | None  # earliest / latest message log time, ns; None without messages
    end_time: int | None
    attachment_names: list[str]  # in file order
    metadata: dict[str, dict[str, str]]  # name -> key/values; a later record of a name wins
    complete: bool  # the file had a valid footer and summary
    message_count: int = field(default=0)


# ---------------------------------------------------------------- finished files


@dataclass
class _Summary:
    schemas: dict[int, SchemaRec] = field(default_factory=dict)
    channels: dict[int, ChannelRec] = field(default_factory=dict)
    statistics: StatisticsRec | None = None
    chunk_indexes: list[ChunkIndexRec] = field(default_factory=list)
    attachment_indexes: list[AttachmentIndexRec] = field(default_factory=list)
    metadata_indexes: list[MetadataIndexRec] = field(default_factory=list)
    has_summary: bool = False  # False: valid footer with summary_start == 0


def _probe_summary(f: BinaryIO, size: int) -> _Summary | None:
    """The summary of a finished file, or None when the file is not finished and valid.

    "Finished" is checked, not assumed: closing magic, a Footer of the right size right before
    it, offsets inside the file, the summary CRC32 (when the writer stored one) and every
    summary record parsing up to the footer. A file cut at an unlucky byte cannot pass all of
    that by chance, which is what makes it safe to hand such a file to the stock reader.
    """
    tail = FOOTER_RECORD_SIZE + MAGIC_SIZE
    if size < MAGIC_SIZE + RECORD_HEAD_SIZE + tail:
        return None
    footer_offset = size - tail
    f.seek(footer_offset)
    raw = f.read(tail)
    if len(raw) != tail or raw[FOOTER_RECORD_SIZE:] != MAGIC:
        return None
    opcode, length, summary_start, offsets_start, summary_crc = FOOTER_RECORD.unpack_from(raw, 0)
    if opcode != OP_FOOTER or length != FOOTER_CONTENT_SIZE:
        return None
    region_start = summary_start or offsets_start or footer_offset
    if not MAGIC_SIZE < region_start <= footer_offset:
        return None
    if summary_start and offsets_start and not summary_start <= offsets_start <= footer_offset:
        return None
    f.seek(region_start)
    region = f.read(footer_offset - region_start)
    if len(region) != footer_offset - region_start:
        return None
    if summary_crc and zlib.crc32(raw[: FOOTER_RECORD_SIZE - 4], zlib.crc32(region)) != summary_crc:
        return None
    out = _Summary(has_summary=bool(summary_start))
    pos = 0
    n = len(region)
    try:
        while pos < n:
            if n - pos < RECORD_HEAD_SIZE:
                return None
            op, ln = RECORD_HEAD.unpack_from(region, pos)
            body, end = pos + RECORD_HEAD_SIZE, pos + RECORD_HEAD_SIZE + ln
            if end > n:
                return None
            if op == OP_SCHEMA:
                schema = parse_schema(region, body, end)
                out.schemas[schema.id] = schema
            elif op == OP_CHANNEL:
                channel = parse_channel(region, body, end)
                out.channels[channel.id] = channel
            elif op == OP_STATISTICS:
                out.statistics = parse_statistics(region, body, end)
            elif op == OP_CHUNK_INDEX:
                out.chunk_indexes.append(parse_chunk_index(region, body, end))
            elif op == OP_ATTACHMENT_INDEX:
                out.attachment_indexes.append(parse_attachment_index(region, body, end))
            elif op == OP_METADATA_INDEX:
                out.metadata_indexes.append(parse_metadata_index(region, body, end))
            elif op == 0:
                return None
            # Summary Offsets and unknown (extension) records need no parsing.
            pos = end
    except CorruptRecord:
        return None
    # The stock reader trusts these blindly; make sure they point inside the data section, at a Chunk
    # record framed as the index says (it reads the chunk's own length fields, and allocates what they claim).
    data_end = region_start
    for ci in out.chunk_indexes:
        if ci.chunk_start_offset + ci.chunk_length > data_end or any(
            cid not in out.channels for cid in ci.message_index_offsets
        ):
            return None
        if not _chunk_head_agrees(f, ci):
            return None
    return out


def _chunk_head_agrees(f: BinaryIO, ci: ChunkIndexRec) -> bool:
    """The Chunk record at ``ci``: opcode, length, sizes and compression as its index says."""
    f.seek(ci.chunk_start_offset)
    fixed = RECORD_HEAD_SIZE + CHUNK_FIXED.size + 4
    head = f.read(fixed + len(ci.compression.encode()) + 8)
    if len(head) != fixed + len(ci.compression.encode()) + 8:
        return False
    op, length = RECORD_HEAD.unpack_from(head, 0)
    _start, _stop, usize, _crc = CHUNK_FIXED.unpack_from(head, RECORD_HEAD_SIZE)
    clen = U32.unpack_from(head, fixed - 4)[0]
    csize = U64.unpack_from(head, fixed + clen)[0] if clen == len(ci.compression.encode()) else -1
    return (
        op == OP_CHUNK
        and length == ci.chunk_length - RECORD_HEAD_SIZE
        and head[fixed : fixed + clen] == ci.compression.encode()
        and usize == ci.uncompressed_size
        and csize == ci.compressed_size
        and len(head) + csize <= ci.chunk_length
    )


def _read_indexed(f: BinaryIO, offset: int, length: int, opcode: int) -> tuple[bytes, int]:
    """The content bytes of the record an index points at (and its content length)."""
    f.seek(offset)
    raw = f.read(length)
    if len(raw) != length or length < RECORD_HEAD_SIZE:
        raise CorruptLogError(f"indexed record at offset {offset} runs past the end of the file")
    op, ln = RECORD_HEAD.unpack_from(raw, 0)
    if op != opcode or ln != length - RECORD_HEAD_SIZE:
        raise CorruptLogError(f"index points at offset {offset}, which does not hold the expected record")
    return raw, length


# ---------------------------------------------------------------- helpers


def _open(path: PathLike) -> tuple[BinaryIO, int]:
    f = open(path, "rb")  # noqa: SIM115 -- handed to the caller, which closes it
    try:
        size = os.fstat(f.fileno()).st_size
        check_magic(f.read(MAGIC_SIZE), path)
    except BaseException:
        f.close()
        raise
    return f, size


def _topic_set(topics: Iterable[str] | None) -> set[str] | None:
    if topics is None:
        return None
    if isinstance(topics, str):
        return {topics}  # a bare topic, not an iterable of one-letter topics
    return set(topics)


# ---------------------------------------------------------------- messages


def iter_messages(
    path: PathLike, topics: Iterable[str] | None = None, *, log_time_order: bool = True
) -> Iterator[tuple[str, int, bytes]]:
    """Yield ``(topic, log_time_ns, data)`` for every message (on ``topics``, if given).

    ``log_time_order``: ascending log time, ties in file order; otherwise file order.
    On an unfinished file only messages of records before the first torn/corrupt one appear.
    """
    wanted_topics = _topic_set(topics)
    f, size = _open(path)
    with f:
        summary = _probe_summary(f, size)
        if summary is not None:
            f.seek(0)
            reader = make_reader(f, validate_crcs=True)
            try:
                for _schema, channel, message in reader.iter_messages(
                    topics=None if wanted_topics is None else sorted(wanted_topics), log_time_order=log_time_order
                ):
                    yield channel.topic, message.log_time, message.data
            except _STOCK_READER_ERRORS as exc:
                # A finished file whose summary checks out but whose data does not (a flipped bit in a chunk):
                # what the stock reader raises for that is an implementation detail; ours is CorruptLogError.
                raise CorruptLogError(f"{path}: {type(exc).__name__} reading an indexed chunk: {exc}") from None
            return
        if log_time_order:
            yield from _iter_unfinished_ordered(f, size, path, wanted_topics)
        else:
            yield from _iter_unfinished_file_order(f, size, path, wanted_topics)


_INDEX_HEAD = struct.Struct("<BQHI")  # MessageIndex: opcode, length, channel id, records length
_INDEX_ENTRY = struct.Struct("<QQ")  # (log_time, offset in the chunk's records)


def iter_topic_data(path: PathLike, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]]:
    """``(topic, log_time_ns, data)`` of the given topics in file order, fast: for analyses of long logs.

    A finished file's chunks are decompressed once each and the wanted messages sliced out through the
    chunk's message indexes, without walking the records of every other topic (a 10-minute all.toml log
    holds ~4 million messages, 18 % of them timing records); the stock reader parses every record. An
    unfinished file goes through the sequential scanner, as in ``iter_messages``.
    """
    wanted_topics = set(topics)
    f, size = _open(path)
    with f:
        summary = _probe_summary(f, size)
        if summary is None or not summary.chunk_indexes:
            yield from _iter_unfinished_file_order(f, size, path, wanted_topics)
            return
        want = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in wanted_topics}
        dctx = zstandard.ZstdDecompressor()
        unpack_msg = MESSAGE_HEAD.unpack_from
        found = dict.fromkeys(want, 0)
        for ci in summary.chunk_indexes:
            ids = [cid for cid in ci.message_index_offsets if cid in want]
            if not ids:
                continue
            f.seek(ci.chunk_start_offset)
            raw = f.read(ci.chunk_length)
            try:
                records, _start, _stop = _chunk_records(raw[RECORD_HEAD_SIZE:], dctx)
            except CorruptRecord as exc:
                raise CorruptLogError(f"{path}: chunk at {ci.chunk_start_offset}: {exc}") from None
            entries: list[tuple[int, int, int]] = []  # (offset, log_time, channel)
            for cid in ids:
                f.seek(ci.message_index_offsets[cid])
                head = f.read(_INDEX_HEAD.size)
                op, _ln, icid, rlen = _INDEX_HEAD.unpack(head) if len(head) == _INDEX_HEAD.size else (0, 0, -1, 0)
                if op != OP_MESSAGE_INDEX or icid != cid:
                    raise CorruptLogError(f"{path}: chunk at {ci.chunk_start_offset}: bad message index for {cid}")
                body = f.read(rlen)
                if len(body) != rlen or rlen % _INDEX_ENTRY.size:
                    raise CorruptLogError(f"{path}: chunk at {ci.chunk_start_offset}: torn message index for {cid}")
                entries.extend((off, lt, cid) for lt, off in _INDEX_ENTRY.iter_unpack(body))
                found[cid] += rlen // _INDEX_ENTRY.size
            entries.sort()
            n = len(records)
            for off, lt, cid in entries:
                if off + MESSAGE_HEAD_SIZE > n:
                    raise CorruptLogError(f"{path}: message index points past its chunk ({off} of {n})")
                op, ln, mcid, _seq, mlt, _pt = unpack_msg(records, off)
                # Message indexes carry no CRC: an entry is believed only if it lands on that very message.
                if op != OP_MESSAGE or mcid != cid or mlt != lt or off + RECORD_HEAD_SIZE + ln > n:
                    raise CorruptLogError(
                        f"{path}: chunk at {ci.chunk_start_offset}: index entry {off} is not a message of channel {cid}"
                    )
                yield want[cid], lt, records[off + MESSAGE_HEAD_SIZE : off + RECORD_HEAD_SIZE + ln]
        # Message indexes carry no CRC: a flipped bit in one's length drops entries, each of which checks out. The
        # Statistics record (under the summary CRC) counts every message: a shortfall is a damaged index.
        stats = summary.statistics
        if stats is not None and stats.channel_message_counts:
            for cid, n in found.items():
                if n != stats.channel_message_counts.get(cid, 0):
                    raise CorruptLogError(
                        f"{path}: the message indexes of {want[cid]} list {n} messages, the statistics "
                        f"{stats.channel_message_counts.get(cid, 0)}"
                    )


def _iter_unfinished_file_order(
    f: BinaryIO, size: int, path: PathLike, wanted_topics: set[str] | None
) -> Iterator[tuple[str, int, bytes]]:
    topics: dict[int, str] = {}
    want = None if wanted_topics is None else (lambda ch: ch.topic in wanted_topics)
    for event in Scanner(f, size, path=path, materialize=True, want_channel=want):
        if isinstance(event, ChannelRec):
            topics.setdefault(event.id, event.topic)
        elif isinstance(event, MessageBatch) and event.messages:
            for cid, _seq, log_time, _pub, data in event.messages:
                topic = topics.get(cid)
                if topic is not None:  # a message before its channel breaks the spec; skip it
                    yield topic, log_time, data


def _iter_unfinished_ordered(
    f: BinaryIO, size: int, path: PathLike, wanted_topics: set[str] | None
) -> Iterator[tuple[str, int, bytes]]:
    # Pass 1 validates and locates every intact batch without keeping messages; pass 2 merges
    # batches by log time, decoding each only when its earliest message is due. Memory stays at
    # the batches overlapping in time, not the whole file.
    topics: dict[int, str] = {}
    batches: list[MessageBatch] = []
    for event in Scanner(f, size, path=path, materialize=False):
        if isinstance(event, ChannelRec):
            topics.setdefault(event.id, event.topic)
        elif isinstance(event, MessageBatch) and event.counts:
            batches.append(event)
    wanted = {cid for cid, topic in topics.items() if wanted_topics is None or topic in wanted_topics}
    # Heap entries: (next log time, batch offset, cursor, batch, decoded messages or None).
    # Batch offsets are unique, so comparison never reaches the non-comparable fields.
    heap: list[tuple[int, int, int, MessageBatch, list[tuple[int, str, bytes]] | None]] = [
        (b.start_time, b.offset, 0, b, None) for b in batches if any(cid in wanted for cid in b.counts)
    ]
    heapq.heapify(heap)
    by_time = itemgetter(0)
    while heap:
        _, offset, i, batch, msgs = heap[0]
        if msgs is None:
            try:
                decoded = read_batch(f, batch, wanted)
            except CorruptRecord:
                return  # the file changed under us (a live run rewriting it?): stop cleanly
            msgs = [(lt, topics[cid], data) for cid, _seq, lt, _pub, data in decoded]
            msgs.sort(key=by_time)  # stable: equal times keep file order
            if msgs:
                heapq.heapreplace(heap, (msgs[0][0], offset, 0, batch, msgs))
            else:
                heapq.heappop(heap)
            continue
        heapq.heappop(heap)
        # Yield from this batch for as long as it stays ahead of every other batch.
        limit = (heap[0][0], heap[0][1]) if heap else None
        n = len(msgs)
        while i < n:
            lt, topic, data = msgs[i]
            if limit is not None and (lt, offset) > limit:
                break
            yield topic, lt, data
            i += 1
        if i < n:
            heapq.heappush(heap, (msgs[i][0], offset, i, batch, msgs))


# ---------------------------------------------------------------- summary, attachments, metadata


class EmptyLogError(NotMcapError):
    """A file with no MCAP record at all: an empty log is valid MCAP-wise, but there is nothing to read."""


def read_run_summary(path: PathLike) -> LogSummary:
    """``read_summary`` for the commands that inspect a run: a log that holds nothing is refused by name."""
    summ = read_summary(path)
    held = summ.message_count or summ.topics or summ.schema_names or summ.attachment_names or summ.metadata
    if not summ.complete and not held:
        size = os.stat(path).st_size
        raise EmptyLogError(
            f"{path}: holds no MCAP records ({size} bytes): nothing was logged (a run stopped as it opened its log?)"
        )
    return summ


class NotRunLogError(ValueError):
    """A readable MCAP file that no fswemu run (or replay) wrote: it has no ``run`` metadata record."""


class CutBeforeRunRecordError(NotRunLogError):
    """An unfinished MCAP that ends before its ``run`` metadata record: a log cut short, not another program's."""


def require_run_log(path: PathLike, summ: LogSummary) -> None:
    """Refuse, by name, an MCAP that is not a fswemu run log (the stock ``mcap`` tools' output, another program's).

    Every run and replay writes its ``run`` metadata record as it opens the log, so even a crashed run's log
    has it; without it the topics, if any, are someone else's and the analyses would report nonsense.
    """
    if "run" not in summ.metadata and _cut_before_run_record(summ):
        size = os.stat(path).st_size
        raise CutBeforeRunRecordError(
            f"{path}: the log is cut short before its 'run' record ({size} bytes: only its schemas and channels): "
            "nothing to read (a copy taken as the run opened its log, or a truncated file?)"
        )
    if "run" not in summ.metadata:
        held = ", ".join(sorted(summ.metadata)) or "none"
        raise NotRunLogError(f"{path}: not a fswemu run log (no 'run' metadata record; metadata records: {held})")


def _cut_before_run_record(summ: LogSummary) -> bool:
    """Whether an unfinished log stops where a run's ``run`` record would still be to come.

    A run (and a replay) writes its schemas and channels, then the ``run`` record, then its attachments and
    messages: an unfinished file with definitions and nothing else was cut in that first stretch. One that
    holds any other record (a metadata record, an attachment, a message) got past it without one."""
    return not summ.complete and not (summ.metadata or summ.attachment_names or summ.message_count)


def refuse_overwrite(out: PathLike, inputs: Iterable[PathLike], error: type[Exception]) -> None:
    """Raise ``error`` when the output file ``out`` is one of ``inputs`` (by inode: links and ``./`` included).

    Checked before anything is written: a report written over its own run log destroys the recording.
    """
    if not os.path.exists(out):
        return
    for src in inputs:
        try:
            same = os.path.samefile(src, out)
        except OSError:  # an input that does not exist is reported by whoever reads it
            continue
        if same:
            raise error(f"{out}: is the input {src}: refusing to overwrite it (name another output file)")


def read_summary(path: PathLike) -> LogSummary:
    """Topics and counts, schemas, time range, attachment names and metadata of a run log."""
    f, size = _open(path)
    with f:
        summary = _probe_summary(f, size)
        stats = summary.statistics if summary is not None else None
        if summary is not None and stats is not None and (stats.channel_message_counts or not stats.message_count):
            topics: dict[str, int] = {}
            for cid in sorted(summary.channels):
                topic = summary.channels[cid].topic
                topics[topic] = topics.get(topic, 0) + stats.channel_message_counts.get(cid, 0)
            has_messages = stats.message_count > 0
            return LogSummary(
                topics=topics,
                schema_names=[summary.schemas[sid].name for sid in sorted(summary.schemas)],
                start_time=stats.message_start_time if has_messages else None,
                end_time=stats.message_end_time if has_messages else None,
                attachment_names=[a.name for a in summary.attachment_indexes],
                metadata=_indexed_metadata(f, summary),
                complete=True,
                message_count=stats.message_count,
            )
        return _scan_summary(f, size, path, complete=summary is not None)


def _scan_summary(f: BinaryIO, size: int, path: PathLike, *, complete: bool) -> LogSummary:
    schemas: dict[int, str] = {}
    channels: dict[int, str] = {}
    counts: dict[int, int] = {}
    attachments: list[str] = []
    metadata: dict[str, dict[str, str]] = {}
    lo: int | None = None
    hi: int | None = None
    for event in Scanner(f, size, path=path, materialize=False):
        if isinstance(event, MessageBatch):
            if not event.counts:
                continue
            for cid, count in event.counts.items():
                counts[cid] = counts.get(cid, 0) + count
            lo = event.start_time if lo is None else min(lo, event.start_time)
            hi = event.end_time if hi is None else max(hi, event.end_time)
        elif isinstance(event, ChannelRec):
            channels.setdefault(event.id, event.topic)
        elif isinstance(event, SchemaRec):
            schemas.setdefault(event.id, event.name)
        elif isinstance(event, AttachmentRec):
            attachments.append(event.name)
        elif isinstance(event, MetadataRec):
            metadata[event.name] = event.metadata
    topics: dict[str, int] = {}
    for cid in sorted(channels):
        topics[channels[cid]] = topics.get(channels[cid], 0) + counts.get(cid, 0)
    return LogSummary(
        topics=topics,
        schema_names=[schemas[sid] for sid in sorted(schemas)],
        start_time=lo,
        end_time=hi,
        attachment_names=attachments,
        metadata=metadata,
        complete=complete,
        # Messages on channels never defined cannot be named by topic; count only the rest.
        message_count=sum(topics.values()),
    )


def _indexed_metadata(f: BinaryIO, summary: _Summary) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for index in summary.metadata_indexes:
        raw, length = _read_indexed(f, index.offset, index.length, OP_METADATA)
        try:
            rec = parse_metadata(raw, RECORD_HEAD_SIZE, length, index.offset, length)
        except CorruptRecord as exc:
            raise CorruptLogError(f"metadata record at offset {index.offset}: {exc}") from None
        out[rec.name] = rec.metadata
    return out


def read_attachments(path: PathLike) -> dict[str, bytes]:
    """Attachment name -> data (a later attachment of the same name wins). CRCs are checked."""
    f, size = _open(path)
    with f:
        summary = _probe_summary(f, size)
        if summary is not None and summary.has_summary:
            out: dict[str, bytes] = {}
            for index in summary.attachment_indexes:
                raw, length = _read_indexed(f, index.offset, index.length, OP_ATTACHMENT)
                try:
                    rec = parse_attachment(raw, RECORD_HEAD_SIZE, length, index.offset, length)
                except CorruptRecord as exc:
                    raise CorruptLogError(f"attachment at offset {index.offset}: {exc}") from None
                if rec.crc_ok is False:
                    raise CorruptLogError(f"attachment {rec.name!r} at offset {index.offset}: CRC32 mismatch")
                out[rec.name] = rec.data
            return out
        return {
            event.name: event.data
            for event in Scanner(f, size, path=path, materialize=False)
            if isinstance(event, AttachmentRec)
        }


def read_early_attachment(path: PathLike, name: str) -> bytes | None:
    """The data of the first attachment called ``name`` before the log's first message (None: there is none).

    A run (and a replay) attaches what it flies as it opens its log, ahead of any message: this reads the
    file from its start and stops there, so a log still being written costs its first records, not its
    length, and a torn end is no matter. Its CRC is checked, as every sequential read checks it."""
    f, size = _open(path)
    with f:
        for event in Scanner(f, size, path=path, materialize=False):
            if isinstance(event, AttachmentRec) and event.name == name:
                return event.data
            if isinstance(event, MessageBatch):
                return None
    return None


def read_metadata(path: PathLike) -> dict[str, dict[str, str]]:
    """Metadata record name -> key/values (a later record of the same name wins)."""
    f, size = _open(path)
    with f:
        summary = _probe_summary(f, size)
        if summary is not None and summary.has_summary:
            return _indexed_metadata(f, summary)
        return {
            event.name: event.metadata
            for event in Scanner(f, size, path=path, materialize=False)
            if isinstance(event, MetadataRec)
        }


# ---------------------------------------------------------------- health


@dataclass(frozen=True)
class LogHealth:
    """Whether every record of a log reads back, checked over the whole file (``check_log``).

    The readers above touch only what they are asked for (the chunks of the wanted topics), so damage elsewhere
    goes unnoticed by them; this looks at everything.
    """

    # corrupt chunks: {"offset", "bytes", "reason", "topics": [topics the chunk held, per the index]}
    damaged_chunks: list[dict[str, Any]]
    # other corrupt records (attachments, metadata, ...): {"offset", "bytes", "kind", "reason"}
    damaged_records: list[dict[str, Any]]
    # unfinished logs: bytes past what the sequential readers read (the first damage or the crash's torn tail)
    unread_bytes: int
    read_stopped: str | None  # unfinished logs: where and why the sequential readers stop; None for finished ones

    @property
    def damaged(self) -> bool:
        return bool(self.damaged_chunks or self.damaged_records)


def check_log(path: PathLike) -> LogHealth:
    """Check every chunk (decompressed, CRC32), attachment (CRC32) and metadata record of a run log.

    A finished file is checked through its index; an unfinished one is scanned to its end, stepping over damage
    the way ``salvage`` does, so a hole in the middle of a crashed run's log is reported as one.
    """
    f, size = _open(path)
    with f:
        summary = _probe_summary(f, size)
        if summary is not None:
            return _check_indexed(f, summary)
        scanner = Scanner(f, size, path=path, materialize=False, skip_corrupt_chunks=True)
        topic_of: dict[int, str] = {}
        for event in scanner:
            if isinstance(event, ChannelRec):
                topic_of.setdefault(event.id, event.topic)
        chunks = [
            {
                "offset": c.offset,
                "bytes": c.length,
                "reason": c.reason,
                "topics": sorted({topic_of.get(cid, f"channel id {cid}") for cid in c.counts}),
            }
            for c in scanner.skipped
            if c.kind == "Chunk"
        ]
        others = skipped_records(scanner.skipped)
        if scanner.skipped:
            # the readers do not step over damage: they stop at the first damaged record
            first = scanner.skipped[0]
            stopped = f"{first.kind} record at offset {first.offset} {first.reason}"
            unread = size - first.offset
        else:
            stopped = scanner.stop_reason
            unread = 0 if scanner.reached_end else size - scanner.good_end
        if scanner.stopped_at_damage:
            # damage that cannot be stepped over (a corrupt length): the rest of the file is not read
            rest = size - scanner.good_end
            others.append({"offset": scanner.good_end, "bytes": rest, "kind": "record", "reason": scanner.stop_reason})
        return LogHealth(chunks, others, unread, stopped)


def _check_indexed(f: BinaryIO, summary: _Summary) -> LogHealth:
    chunks: list[dict[str, Any]] = []
    others: list[dict[str, Any]] = []
    dctx = zstandard.ZstdDecompressor()
    for ci in summary.chunk_indexes:
        f.seek(ci.chunk_start_offset)
        raw = f.read(ci.chunk_length)
        try:
            _chunk_records(raw[RECORD_HEAD_SIZE:], dctx)
        except (CorruptRecord, _Unsupported) as exc:
            topics = sorted({summary.channels[cid].topic for cid in ci.message_index_offsets})
            chunks.append(
                {"offset": ci.chunk_start_offset, "bytes": ci.chunk_length, "reason": str(exc), "topics": topics}
            )
    for ai in summary.attachment_indexes:
        try:
            raw, length = _read_indexed(f, ai.offset, ai.length, OP_ATTACHMENT)
            rec = parse_attachment(raw, RECORD_HEAD_SIZE, length, ai.offset, length)
            if rec.crc_ok is False:
                raise CorruptRecord("CRC32 mismatch")
        except (CorruptRecord, CorruptLogError) as exc:
            others.append(
                {"offset": ai.offset, "bytes": ai.length, "kind": "Attachment", "reason": f"{ai.name!r}: {exc}"}
            )
    for mi in summary.metadata_indexes:
        try:
            raw, length = _read_indexed(f, mi.offset, mi.length, OP_METADATA)
            parse_metadata(raw, RECORD_HEAD_SIZE, length, mi.offset, length)
        except (CorruptRecord, CorruptLogError) as exc:
            others.append(
                {"offset": mi.offset, "bytes": mi.length, "kind": "Metadata", "reason": f"{mi.name!r}: {exc}"}
            )
    return LogHealth(chunks, others, 0, None)
