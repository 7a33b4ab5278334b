"""Rebuild a complete, indexed MCAP from a run log that was cut off (a crashed run).

The source is walked with the validating :class:`~tools.runlog._scan.Scanner`: every schema,
channel, attachment and metadata record and every chunk that is intact (CRC32s checked where
the writer stored them) up to the first torn record is copied, in file order, into a
fresh file written by :class:`~tools.runlog.writer.McapWriter`, which supplies the summary,
indexes, statistics and footer the crash never wrote. Message sequence numbers, publish times
and log times are kept as they were; chunk boundaries are the new writer's own.

A chunk that is corrupt (CRC32 mismatch, undecompressable) but still framed -- its record length
lands on the next record -- is skipped, and the scan goes on after it: the report lists each one,
with the messages it held per topic and their log-time span where the message indexes after it say.
A corrupt attachment, metadata, schema or channel record is skipped the same way. A record whose
length is corrupt cannot be stepped over: it ends the scan there, as a cut does.

Exit status (:attr:`SalvageReport.exit_status`, what ``fswemu salvage`` returns): 0 when everything the
source holds was recovered -- a finished file, or one a crash cut short (a torn last record, a zero-filled
tail: what was never written whole is not in the file to recover); 1 when the source was damaged and the
output lacks some of what it held (a record skipped, the scan ended at damage before the file's end, or
the data section's CRC32 disagrees); 2 (``SalvageError``/``OSError``) when nothing was written.

The output is first written beside ``dst`` and renamed into place, so a failed salvage never
leaves a half-written ``dst``.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from ._format import AttachmentRec, ChannelRec, MetadataRec, SchemaRec
from ._scan import MessageBatch, NotMcapError, Scanner, skipped_records
from .writer import McapWriter

__all__ = ["SalvageError", "SalvageReport", "main_salvage", "salvage"]


class SalvageError(Exception):
    """The source cannot be salvaged (it is not an MCAP file, or it is the destination)."""


@dataclass
class SalvageReport:
    """What :func:`salvage` recovered from ``src`` and wrote to ``dst``."""

    src: Path
    dst: Path
    messages_recovered: int
    chunks_recovered: int
    bytes_dropped: int  # source bytes past the last intact record (0 if the data section was whole)
    attachments: list[str]  # names, in file order
    metadata: list[str]  # metadata record names, in file order
    topics: dict[str, int]  # topic -> messages recovered (every recovered channel's topic)
    source_size: int = 0
    data_section_intact: bool = False  # the source's data section reached its DataEnd/Footer
    stop_reason: str = ""
    warnings: list[str] = field(default_factory=list)
    # corrupt chunks skipped: {"offset", "bytes", "reason", "topics": {topic: messages lost (per the message
    # index after the chunk; empty when there was none)}}
    # (and "start_time_ns", "end_time_ns": the log-time span of those messages, None without the index)
    skipped_chunks: list[dict[str, Any]] = field(default_factory=list)
    # other corrupt records skipped (attachments, metadata, schemas, channels): {"offset", "bytes", "kind", "reason"}
    skipped_records: list[dict[str, Any]] = field(default_factory=list)
    # the scan ended at a damaged record with more of the file after it (not where a crash cut the file)
    stopped_at_damage: bool = False
    data_crc_ok: bool | None = None  # the source's DataEnd CRC32 against its data section (None: none stored/read)

    @property
    def bytes_skipped(self) -> int:
        return sum(int(c["bytes"]) for c in self.skipped_chunks) + sum(int(r["bytes"]) for r in self.skipped_records)

    @property
    def lost_data(self) -> bool:
        """Whether the output lacks something the source held (beyond a crash's torn last record)."""
        return bool(self.skipped_chunks or self.skipped_records or self.stopped_at_damage or self.data_crc_ok is False)

    @property
    def exit_status(self) -> int:
        """0: a complete recovery; 1: the source was damaged and something it held is not in the output."""
        return 1 if self.lost_data else 0

    def __str__(self) -> str:
        if self.data_section_intact and not self.lost_data:
            state = "data section intact, nothing dropped"
        elif self.data_section_intact:
            state = "data section read to its end, but damaged records skipped (below)"
        elif self.stopped_at_damage:
            state = f"DAMAGED, {self.bytes_dropped:,} bytes after the damage not recovered"
        else:
            state = f"cut off, {self.bytes_dropped:,} trailing bytes dropped"
        lines = [
            f"salvaged {self.src} -> {self.dst}",
            f"  source: {self.source_size:,} bytes, {state}",
            f"  scan stopped: {self.stop_reason}",
            f"  recovered: {self.messages_recovered:,} messages from {self.chunks_recovered:,} chunks "
            f"on {len(self.topics)} topics, {len(self.attachments)} attachments, "
            f"{len(self.metadata)} metadata records",
        ]
        width = max((len(t) for t in self.topics), default=0)
        lines += [f"    {topic:<{width}}  {count:,}" for topic, count in self.topics.items()]
        if self.skipped_chunks:
            lost: dict[str, int] = {}
            for c in self.skipped_chunks:
                for topic, n in c["topics"].items():
                    lost[topic] = lost.get(topic, 0) + n
            lines.append(
                f"  SKIPPED {len(self.skipped_chunks):,} corrupt chunk(s), "
                f"{sum(int(c['bytes']) for c in self.skipped_chunks):,} bytes; "
                + (f"{sum(lost.values()):,} messages lost on {len(lost)} topics" if lost else "messages lost unknown")
            )
            lines += [
                f"    chunk at offset {c['offset']:,} ({c['bytes']:,} bytes) {c['reason']}" for c in self.skipped_chunks
            ]
            lines += [f"    lost {topic:<{width}}  {n:,}" for topic, n in sorted(lost.items())]
            span = _span_text(self.skipped_chunks)
            if span:
                lines.append(f"    lost log time {span}")
        if self.skipped_records:
            lines.append(f"  SKIPPED {len(self.skipped_records):,} other corrupt record(s):")
            lines += [
                f"    {r['kind']} at offset {r['offset']:,} ({r['bytes']:,} bytes) {r['reason']}"
                for r in self.skipped_records
            ]
        if self.stopped_at_damage:
            at = self.source_size - self.bytes_dropped
            lines.append(
                f"  LOST: the {self.bytes_dropped:,} bytes from the damaged record at offset {at:,} on were not "
                "read: whatever they hold is not in the output"
            )
        lines += [f"  warning: {w}" for w in self.warnings]
        if self.lost_data:
            lines.append("  INCOMPLETE: the source was damaged; the output lacks some of what it held (exit status 1)")
        return "\n".join(lines)


def _span_text(chunks: list[dict[str, Any]]) -> str:
    """The log-time span of the messages in skipped chunks, as far as their message indexes say."""
    starts = [c["start_time_ns"] for c in chunks if c.get("start_time_ns") is not None]
    ends = [c["end_time_ns"] for c in chunks if c.get("end_time_ns") is not None]
    if not starts or not ends:
        return ""
    unknown = sum(1 for c in chunks if c.get("start_time_ns") is None)
    note = f" ({unknown} chunk(s) without a message index: their span is unknown)" if unknown else ""
    return f"{min(starts) / 1e9:.3f} s to {max(ends) / 1e9:.3f} s{note}"


def salvage(src: Path, dst: Path) -> SalvageReport:
    """Write to ``dst`` a complete MCAP holding everything intact in ``src``; report on it.

    Raises :class:`SalvageError` if ``src`` is not an MCAP file or is ``dst`` itself, and
    ``OSError`` if ``src`` cannot be read or ``dst`` written.
    """
    src, named = Path(src), Path(dst)
    if named.exists() and src.exists() and os.path.samefile(src, named):
        raise SalvageError(f"{src}: refusing to salvage a file onto itself")
    # a symlink is written through, not replaced by a file of its own; the temporary file goes beside the target
    dst = Path(os.path.realpath(named))
    if dst.exists() and not dst.is_file():
        raise SalvageError(f"{named}: not a regular file (a directory, a pipe or a device): give a file to write")
    tmp = dst.with_name(f".{dst.name}.salvage-tmp")
    try:
        with open(src, "rb") as f, open(tmp, "wb") as out:
            report = _copy(f, os.fstat(f.fileno()).st_size, src, dst, out)
        os.replace(tmp, dst)
    except NotMcapError as exc:
        raise SalvageError(str(exc)) from None
    except OSError as exc:
        if exc.filename in (str(tmp), str(dst)):  # the user named dst; the temporary file beside it is ours
            raise OSError(exc.errno, exc.strerror, str(named)) from None
        if exc.filename is None:  # a write that failed after the open: a full disk
            raise OSError(exc.errno, exc.strerror, str(named)) from None
        raise
    finally:
        if tmp.exists():
            tmp.unlink()
    return report


def _copy(f: BinaryIO, size: int, src: Path, dst: Path, out: BinaryIO) -> SalvageReport:
    scanner = Scanner(f, size, path=src, materialize=True, skip_corrupt_chunks=True)
    writer: McapWriter | None = None
    schema_ids: dict[int, int] = {}  # source id -> new id
    schemas: dict[int, SchemaRec] = {}
    channel_ids: dict[int, int] = {}
    channels: dict[int, ChannelRec] = {}
    topics: dict[str, int] = {}
    attachments: list[str] = []
    metadata: list[str] = []
    warnings: list[str] = []
    messages = 0
    chunks = 0
    orphans = 0

    def open_writer() -> McapWriter:
        header = scanner.header
        library = f"{header.library} (salvaged by fswemu runlog)" if header else "fswemu runlog salvage"
        return McapWriter(out, profile=header.profile if header else "", library=library)

    for event in scanner:
        if writer is None:
            writer = open_writer()
        if isinstance(event, MessageBatch):
            if event.chunked:
                chunks += 1
            add = writer._add_message_seq
            for cid, seq, log_time, publish_time, data in event.messages or ():
                new_cid = channel_ids.get(cid)
                if new_cid is None:
                    orphans += 1  # no Channel record precedes it: nothing to file it under
                    continue
                add(new_cid, seq, log_time, publish_time, data)
                topic = channels[cid].topic
                topics[topic] = topics.get(topic, 0) + 1
                messages += 1
        elif isinstance(event, SchemaRec):
            if event.id in schemas:
                if schemas[event.id] != event:
                    warnings.append(f"schema id {event.id} is defined twice, differently; kept the first")
                continue
            schemas[event.id] = event
            schema_ids[event.id] = writer.add_schema(event.name, event.encoding, event.data)
        elif isinstance(event, ChannelRec):
            if event.id in channels:
                if channels[event.id] != event:
                    warnings.append(f"channel id {event.id} is defined twice, differently; kept the first")
                continue
            schema_id = 0
            if event.schema_id:
                if event.schema_id in schema_ids:
                    schema_id = schema_ids[event.schema_id]
                else:
                    warnings.append(
                        f"channel {event.topic!r} refers to schema id {event.schema_id}, which is not "
                        "defined before it; written without a schema"
                    )
            channels[event.id] = event
            channel_ids[event.id] = writer.add_channel(event.topic, event.message_encoding, schema_id, event.metadata)
            topics.setdefault(event.topic, 0)
        elif isinstance(event, AttachmentRec):
            writer.add_attachment(event.name, event.media_type, event.data, event.log_time, event.create_time)
            attachments.append(event.name)
        elif isinstance(event, MetadataRec):
            writer.add_metadata(event.name, event.metadata)
            metadata.append(event.name)
    if writer is None:
        writer = open_writer()
    writer.finish()

    if orphans:
        warnings.append(f"{orphans:,} messages name a channel id with no Channel record; dropped")
    if scanner.data_crc_ok is False and not scanner.skipped:  # a skipped chunk explains the mismatch
        warnings.append("the DataEnd CRC32 does not match the source's data section")
    topic_of = {cid: ch.topic for cid, ch in channels.items()}
    skipped = [
        {
            "offset": c.offset,
            "bytes": c.length,
            "reason": c.reason,
            "topics": {topic_of.get(cid, f"channel id {cid}"): n for cid, n in sorted(c.counts.items())},
            "start_time_ns": c.start_time,
            "end_time_ns": c.end_time,
        }
        for c in scanner.skipped
        if c.kind == "Chunk"
    ]
    others = skipped_records(scanner.skipped)
    return SalvageReport(
        src=src,
        dst=dst,
        messages_recovered=messages,
        chunks_recovered=chunks,
        bytes_dropped=0 if scanner.reached_end else size - scanner.good_end,
        attachments=attachments,
        metadata=metadata,
        topics=topics,
        source_size=size,
        data_section_intact=scanner.reached_end,
        stop_reason=scanner.stop_reason,
        warnings=warnings,
        skipped_chunks=skipped,
        skipped_records=others,
        stopped_at_damage=scanner.stopped_at_damage,
        data_crc_ok=scanner.data_crc_ok if not scanner.skipped else None,
    )


def main_salvage(src: str, dst: str) -> int:
    """``fswemu salvage SRC DST``: the report on standard output; returns :attr:`SalvageReport.exit_status`."""
    try:
        report = salvage(Path(src), Path(dst))
    except SalvageError as exc:
        print(f"fswemu salvage: {exc}", file=sys.stderr)
        return 2
    print(report)
    return report.exit_status
