"""Rebuild a complete, indexed MCAP from a run log that was cut off (a crashed run).

The source is walked with the validating :class:`~tools.runlog._scan.Scanner`: every schema,
channel, attachment and metadata record and every chunk that is intact (CRC32s checked where
the writer stored them) up to the first torn record is copied, in file order, into a
fresh file written by :class:`~tools.runlog.writer.McapWriter`, which supplies the summary,
indexes, statistics and footer the crash never wrote. Message sequence numbers, publish times
and log times are kept as they were; chunk boundaries are the new writer's own.

A chunk that is corrupt (CRC32 mismatch, undecompressable) but still framed -- its record length
lands on the next record -- is skipped, and the scan goes on after it: the report lists each one,
with the messages it held per topic where the message indexes after it say. Any other damage
(a corrupt length, an attachment, a metadata record) ends the scan there, as a cut does.

The output is first written beside ``dst`` and renamed into place, so a failed salvage never
leaves a half-written ``dst``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from ._format import AttachmentRec, ChannelRec, MetadataRec, SchemaRec
from ._scan import MessageBatch, NotMcapError, Scanner
from .writer import McapWriter

__all__ = ["SalvageError", "SalvageReport", "salvage"]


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
    skipped_chunks: list[dict[str, Any]] = field(default_factory=list)

    @property
    def bytes_skipped(self) -> int:
        return sum(int(c["bytes"]) for c in self.skipped_chunks)

    def __str__(self) -> str:
        if self.data_section_intact and not self.skipped_chunks:
            state = "data section intact, nothing dropped"
        elif self.data_section_intact:
            state = "data section read to its end, but corrupt chunks skipped (below)"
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
                f"  SKIPPED {len(self.skipped_chunks):,} corrupt chunk(s), {self.bytes_skipped:,} bytes; "
                + (f"{sum(lost.values()):,} messages lost on {len(lost)} topics" if lost else "messages lost unknown")
            )
            lines += [
                f"    chunk at offset {c['offset']:,} ({c['bytes']:,} bytes) {c['reason']}" for c in self.skipped_chunks
            ]
            lines += [f"    lost {topic:<{width}}  {n:,}" for topic, n in sorted(lost.items())]
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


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
        }
        for c in scanner.skipped
    ]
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
    )
