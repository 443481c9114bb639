"""Test oracle, the former pure-Python candump frame log that the batched, compiled one (hilgate.records.FrameLog)
is checked against: every drain formats its frames' lines at once, one time stamp text per frame unless every frame
of the drain has the same one, a stable sort by time when the drain spans several channels, and one write.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from hilgate.canframe import batch_io
from hilgate.records import candump_prefix

_STAMP = "({:017.6f})".format  # candump's (%010lu.%06lu)


class FrameLog:
    """candump-format log of every frame seen on a set of in-process channels (an extra bus endpoint each).

    Per frame, a drain reads the attributes its line depends on, looks up the cached line prefix of its kind
    (channel, id, flags) and writes its data's hex digits; the time stamp, the costliest part of a line, is
    formatted once per drain when every frame of it has the same one (a lockstep cycle's), else once per frame;
    the drain's lines are written with one join and one write."""

    def __init__(self, path: str | Path, buses: dict[str, Any]) -> None:
        self._fh = Path(path).open("w", buffering=1 << 16)  # noqa: SIM115 - closed by close()
        self._buses = buses  # the channel name written in the log -> a LoopbackBus endpoint that only listens
        self.frames = 0
        # per channel: its name, the bus's receive_all, the prefixes of its data frames by (id, flags)
        self._plan: list[tuple[str, Callable[[], list[Any]], dict[tuple[Any, ...], str]]] = [
            (channel, batch_io(bus).receive_all, {}) for channel, bus in buses.items()]

    def drain(self) -> None:
        """Write every frame received since the last call (outside the timed compute), in time order across
        the channels as `candump -L any` logs them (frames of one instant stay in channel order)."""
        stamps: list[float] = []
        lines: list[str] = []  # each frame's line after its time stamp, without the newline
        add = lines.append
        channels = 0
        for channel, receive_all, prefixes in self._plan:
            msgs = receive_all()
            if not msgs:
                continue
            channels += 1
            get = prefixes.get
            for msg in msgs:
                prefix = get((msg.arbitration_id, msg.is_fd, msg.bitrate_switch, msg.error_state_indicator,
                              msg.is_extended_id, msg.is_error_frame, msg.is_remote_frame))
                if prefix is None:  # a kind of frame not seen yet on this channel, or a remote frame
                    add(self._new_line(channel, prefixes, msg))
                else:
                    add(prefix + msg.data.hex().upper())
            stamps += [msg.timestamp for msg in msgs]
        n = len(lines)
        if not n:
            return
        self.frames += n
        first = stamps[0]
        # one instant (equal, and not zero: 0.0 and -0.0 are equal but written apart): one time stamp text, and
        # no reordering
        if first and stamps.count(first) == n:
            stamp = _STAMP(first)
            self._fh.write(stamp + ("\n" + stamp).join(lines) + "\n")
            return
        text = [_STAMP(t) + line for t, line in zip(stamps, lines, strict=True)]
        if channels > 1:  # a stable sort by time, as sorting (time, line) pairs by time would make it
            text = [text[i] for i in sorted(range(n), key=stamps.__getitem__)]
        self._fh.write("\n".join(text) + "\n")

    def _new_line(self, channel: str, prefixes: dict[tuple[Any, ...], str], msg: Any) -> str:
        """The line of a frame whose prefix is not cached (after its time stamp): the prefix is cached for a data
        frame; a remote frame's body is 'R', then its DLC when it is not zero (as candump writes it)."""
        key = (msg.arbitration_id, msg.is_fd, msg.bitrate_switch, msg.error_state_indicator, msg.is_extended_id,
               msg.is_error_frame)
        prefix = candump_prefix(channel, *key)
        if msg.is_remote_frame:
            return prefix + (f"R{msg.dlc:X}" if 0 < msg.dlc <= 8 else "R")
        prefixes[(*key, False)] = prefix
        return prefix + msg.data.hex().upper()

    def close(self) -> None:
        self.drain()
        self._fh.close()
        for bus in self._buses.values():
            bus.shutdown()
