"""The recorder module: every key under the namespace → MCAP (`python -m stack.record.recorder`).

The Zenoh callback only queues (the runtime's subscription); the handler on the worker only appends
to a list; a timer on the worker writes the list in batches through LogWriter. Parameter changes,
node events and logs are topics like any other, so they are recorded too.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

from stack.config import ConfigError, NonNegFloat, ge, in_range, non_empty, parse_override, to_dict
from stack.record.metadata import METADATA_NAME, build_metadata
from stack.record.patterns import TopicFilter
from stack.record.splitset import continuation, new_set_id
from stack.record.writer import Item, LogWriter, RecordError, WriterOptions
from stack.runtime.main import node_arg_parser
from stack.runtime.node import Node, Received, install_signal_handlers
from stack.runtime.unique import DuplicateNode

DEFAULT_PARAMS = "recorder.yaml"
LIVE_PARAMS = ("include", "exclude")


@dataclasses.dataclass
class RecorderParams(WriterOptions):
    """The writer's options (chunking, compression, flushing, splitting) plus what to record and how."""

    output: Annotated[str, non_empty()] = "logs/{robot}_{time}.mcap"
    include: list[str] = dataclasses.field(default_factory=list)
    exclude: list[str] = dataclasses.field(default_factory=list)
    key_expr: str = ""
    batch_period_s: Annotated[float, in_range(0, 5, open_lo=True)] = 0.05
    queue_depth: Annotated[int, ge(1000)] = 500_000
    duration_s: NonNegFloat = 0.0
    launch_file: str = ""
    configs: dict[str, Any] = dataclasses.field(default_factory=dict)
    seeds: dict[str, Any] = dataclasses.field(default_factory=dict)
    class_names: list[str] = dataclasses.field(default_factory=list)

    def writer_options(self) -> WriterOptions:
        return WriterOptions(**{f.name: getattr(self, f.name) for f in dataclasses.fields(WriterOptions)})


def output_path(template: str, robot: str, node: str) -> Path:
    return Path(template.format(robot=robot, node=node, time=time.strftime("%Y%m%d-%H%M%S")))


class Recorder(Node):
    """Subscribes bw/<robot>/** (or `key_expr`) and writes what passes include/exclude to MCAP."""

    module = "recorder"
    Params = RecorderParams

    def __init__(self, name: str | None = None, *, params_file: str | None = None, **kwargs: Any):
        super().__init__(name, params_file=params_file or DEFAULT_PARAMS, **kwargs)

    def setup(self) -> None:
        p = self.p
        self.error: str | None = None
        self.filter = TopicFilter(p.include, p.exclude)
        self.output = output_path(p.output, self.robot, self.name)
        meta = build_metadata(self.robot, p.launch_file, p.configs, p.seeds, p.class_names, to_dict(p))
        # Restarted by the launcher onto the same path: continue the set in a new file, never overwrite.
        set_id = new_set_id(os.environ.get("BW_LAUNCH_ID", ""), self.name)
        first_index, previous = continuation(self.output, set_id)
        try:
            self.writer: LogWriter | None = LogWriter(
                self.output,
                p.writer_options(),
                {METADATA_NAME: meta},
                set_id=set_id,
                first_index=first_index,
                previous=previous,
            )
        except RecordError as e:  # reported by the caller (node.error), which closes the node
            self.writer, self.error = None, str(e)
            return
        self._pending: list[Item] = []
        self.sub = self.subscribe(
            p.key_expr or f"bw/{self.robot}/**", self._on_message, raw=True, queue="fifo", depth=p.queue_depth
        )
        self._dropped_seen = 0
        self.every(p.batch_period_s, self.write_pending)
        self.every(1.0, self._check_drops)
        if p.duration_s > 0:
            self.every(p.duration_s, self.stop)
        self.log.info(
            "recording %s to %s%s",
            self.sub.key,
            self.writer.path,
            f" (continuing {previous.name}: restarted)" if previous else "",
        )

    def _on_message(self, payload: bytes, info: Received) -> None:  # the hot path: append only
        self._pending.append((info.key, info.encoding, info.header, info.receipt_ns, payload))

    def write_pending(self) -> None:
        """Write the batch received since the last call (on the worker)."""
        if not self._pending or self.error:
            self._pending.clear()
            return
        batch, self._pending = self._pending, []
        keep = self.filter
        assert self.writer is not None  # None only with self.error set
        try:
            self.writer.write_batch(item for item in batch if keep(item[0]))
        except RecordError as e:
            self._failed(str(e))

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        """Lockstep: everything stamped up to this tick is on disk before the tick is acknowledged, so a
        SIGKILL loses nothing the simulator has stepped past (the clock of this very tick may still be on
        its way on the wildcard subscription: it is written with the next one)."""
        self.sub.drain()
        self.write_pending()
        if not self.error:
            assert self.writer is not None  # None only with self.error set
            try:
                self.writer.maybe_flush(force=True)
            except RecordError as e:
                self._failed(str(e))

    def _check_drops(self) -> None:
        if self.error:
            return
        assert self.writer is not None  # None only with self.error set
        try:
            self.writer.maybe_flush()
        except RecordError as e:
            self._failed(str(e))
            return
        dropped = self.sub.dropped
        if dropped > self._dropped_seen:
            self.log.warning(
                "recorder queue overflowed: %d messages dropped (queue_depth %d)",
                dropped - self._dropped_seen,
                self.p.queue_depth,
            )
            self._dropped_seen = dropped

    def _failed(self, reason: str) -> None:
        self.error = reason
        self.log.error("recording stopped: %s", reason)
        self.stop()

    def on_param_change(self, name: str, old: Any, new: Any) -> None:
        if name not in LIVE_PARAMS:
            raise ValueError(f"{name}: cannot change while recording (only {', '.join(LIVE_PARAMS)})")
        self.write_pending()
        self.filter = TopicFilter(self.p.include, self.p.exclude)

    def on_shutdown(self) -> None:
        """Write what is still queued, then the summary."""
        if self.writer is None:
            return
        self.sub.drain()  # messages that arrived before stop() but were not handled yet
        self.write_pending()
        try:
            self.writer.add_metadata(
                f"{METADATA_NAME}.end",
                {
                    "messages": str(self.writer.messages),
                    "bytes": str(self.writer.bytes),
                    "dropped_by_recorder": str(self.sub.dropped),
                    "error": self.error or "",
                },
            )
            files = self.writer.close()
        except RecordError as e:
            self.error = self.error or str(e)
            self.log.error("closing the log failed: %s", e)
            return
        self.log.info(
            "wrote %d messages (%.1f MB) to %s",
            self.writer.messages,
            self.writer.bytes / 1e6,
            ", ".join(map(str, files)),
        )


def main(argv: Sequence[str] | None = None) -> int:
    """Like the runtime's node_main, but the exit status says whether the log was written."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    args = node_arg_parser("recorder").parse_args(argv)
    try:
        overrides = dict(parse_override(s) for s in args.set)
        node = Recorder(
            args.name,
            robot=args.robot,
            params_file=args.params,
            overrides=overrides,
            zenoh_config=args.zenoh,
            time_source=args.time,
        )
    except ConfigError as e:
        print(f"recorder: configuration error: {e}", file=sys.stderr)
        return 2
    except DuplicateNode as e:
        print(f"recorder: {e}", file=sys.stderr)
        return 2
    if node.error:
        node.close()
        print(f"recorder: {node.error}", file=sys.stderr)
        return 1
    install_signal_handlers(node)
    try:
        node.run()
    finally:
        node.close()
    if node.error:
        print(f"recorder: {node.error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
