"""The Lab Streaming Layer as this project uses it: loopback-only discovery, the motion-capture
stream description, resolving a stream by name.

LSL stays on this machine: :data:`CONFIG_FILE` (``ResolveScope = machine``, ``KnownPeers =
{127.0.0.1}``, errors-only logging) is pointed at by ``LSLAPICFG`` before liblsl loads, in this
process and in every child process it starts (each loads the configuration once, at import;
processes with different configurations do not find each other). A lab that streams from its
capture PC points ``LSLAPICFG`` at its own configuration before running ``resonance``: an
existing ``LSLAPICFG`` is kept.

The stream: type ``MoCap``, three ``float32`` channels, the description carrying, per channel,
``label``, ``type`` (``PositionX`` ...) and ``unit`` (``meters``, or ``millimeters`` as many
motion-capture apps send), the convention of LSL's motion-capture apps.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from dynamics.errors import MotorResonanceError

CONFIG_FILE = Path(__file__).with_name("lsl_api.cfg")
os.environ.setdefault("LSLAPICFG", str(CONFIG_FILE))

import pylsl  # noqa: E402  (after LSLAPICFG: liblsl reads it when it loads)

__all__ = ["pylsl", "CONFIG_FILE", "STREAM_TYPE", "CHANNEL_TYPES", "UNIT_SCALES",
           "child_environment", "wrist_stream_info", "StreamLayout", "stream_layout",
           "resolve_named", "TwinWatch", "twin_note", "StreamUnusable", "StreamNotFound",
           "StreamSilent", "StreamRefused"]

STREAM_TYPE = "MoCap"
CHANNEL_TYPES = ("PositionX", "PositionY", "PositionZ")
#: Metres per unit of the units a stream's description may declare.
UNIT_SCALES = {"meters": 1.0, "m": 1.0, "metres": 1.0, "centimeters": 0.01, "cm": 0.01,
               "millimeters": 0.001, "mm": 0.001, "millimetres": 0.001}
DEFAULT_LABELS = ("wrist_x", "wrist_y", "wrist_z")
#: Integer channel formats: a wrist in whole units needs a unit of a centimetre or less.
_INTEGER_FORMATS = {pylsl.cf_int8: "int8", pylsl.cf_int16: "int16", pylsl.cf_int32: "int32",
                    pylsl.cf_int64: "int64"}
#: How often (s) :func:`resolve_named` reads its resolver's results and asks its ``give_up``
#: condition (a signal, Ctrl-C or SIGTERM, is handled between reads).
RESOLVE_POLL_S = 0.05
#: After the first stream of the name is found, how long (s) a second sender has to be seen:
#: liblsl's resolver lists a second stream of a name 0.5 s after the first here (10 of 10
#: resolves, two senders in processes of their own), one query wave later; 0.3 s, as this
#: waited before, never saw it. A session goes on watching (:class:`TwinWatch`).
SECOND_SENDER_S = 1.0
#: How often (s) a session's :class:`TwinWatch` reads its resolver's results.
TWIN_CHECK_S = 0.5


class StreamUnusable(MotorResonanceError):
    """A session cannot run on the stream: it did not appear, sent nothing usable, or its
    description was refused (a session ending so leaves no trace or recording behind)."""


class StreamNotFound(StreamUnusable):
    """No stream of the name appeared within the timeout (or it was given up on)."""


class StreamSilent(StreamUnusable):
    """The stream appeared but no sample of it reached the session within the timeout."""


class StreamRefused(StreamUnusable):
    """The stream's description does not say where the wrist is (see :func:`stream_layout`)."""


def child_environment() -> dict:
    """The environment for a child process: this process's, with the same ``LSLAPICFG``."""
    return {**os.environ, "LSLAPICFG": os.environ["LSLAPICFG"]}


def wrist_stream_info(name: str, rate_hz: float, source_id: str, labels=DEFAULT_LABELS,
                      unit: str = "meters") -> pylsl.StreamInfo:
    """The description of a wrist stream (see the module docstring)."""
    info = pylsl.StreamInfo(name, STREAM_TYPE, 3, float(rate_hz), pylsl.cf_float32, source_id)
    channels = info.desc().append_child("channels")
    for label, kind in zip(labels, CHANNEL_TYPES, strict=True):
        channel = channels.append_child("channel")
        channel.append_child_value("label", label)
        channel.append_child_value("type", kind)
        channel.append_child_value("unit", unit)
    info.desc().append_child("acquisition").append_child_value("manufacturer",
                                                               "motor-resonance")
    return info


@dataclass(frozen=True)
class StreamLayout:
    """Which channels of a stream hold the wrist and in what units.

    Attributes
    ----------
    indices : tuple of int
        The x, y, z channels' indices.
    scale : float
        Metres per unit of those channels.
    labels : tuple of str
        Every channel's label, as described (empty strings where there is none).
    unit : str
        The declared unit.
    """

    indices: tuple
    scale: float
    labels: tuple
    unit: str


def stream_layout(info: pylsl.StreamInfo, wanted=None) -> StreamLayout:
    """Read a stream's channel labels and units from its description; ``wanted`` (three
    labels) picks the wrist's channels, else the first three ``Position`` channels, else, in
    a stream of exactly three channels, those three (a stream of more, without three position
    channels, is refused: which three are the wrist, in a rigid body's quaternion and
    position, is not to be guessed).

    Raises
    ------
    StreamRefused
        A wanted label the stream lacks (the message lists those it has), the same label
        wanted twice, no label wanted of a stream of more than three channels that does not
        type three of them as positions, fewer than three channels, channels of text
        (``cf_string``: not positions; a sample that is not a number would end the
        receiver), an unknown or mixed unit, integer channels in a unit coarser than
        centimetres (whole metres cannot hold a wrist).
    """
    labels, types, units = [], [], []
    channel = info.desc().child("channels").child("channel")
    for _ in range(info.channel_count()):
        labels.append(channel.child_value("label"))
        types.append(channel.child_value("type"))
        units.append(channel.child_value("unit").strip().lower())
        channel = channel.next_sibling()
    if info.channel_count() < 3:
        raise StreamRefused(f"stream {info.name()!r} has {info.channel_count()} "
                            f"channels; a wrist needs 3 (x, y, z)")
    if info.channel_format() == pylsl.cf_string:
        raise StreamRefused(f"stream {info.name()!r} sends text (channel format "
                            f"string); a wrist needs numeric channels")
    if wanted is not None and len(set(wanted)) != len(wanted):
        raise StreamRefused(f"the wrist's channels {', '.join(wanted)}: each axis needs "
                            f"a channel of its own")
    if wanted is not None:
        missing = [label for label in wanted if label not in labels]
        if missing:
            raise StreamRefused(f"stream {info.name()!r} has no channel labelled "
                                f"{missing[0]!r}; its channels: "
                                f"{', '.join(label or '?' for label in labels)}")
        indices = tuple(labels.index(label) for label in wanted)
    else:
        positions = [i for i, kind in enumerate(types) if kind.startswith("Position")]
        if len(positions) < 3 and info.channel_count() > 3:
            raise StreamRefused(
                f"stream {info.name()!r} has {info.channel_count()} channels and "
                f"{len(positions)} typed as positions: which are the wrist? Give --channels X "
                f"Y Z among {', '.join(label or '?' for label in labels)}")
        indices = tuple(positions[:3]) if len(positions) >= 3 else (0, 1, 2)
    chosen = {units[i] or "meters" for i in indices}
    if len(chosen) != 1 or next(iter(chosen)) not in UNIT_SCALES:
        raise StreamRefused(f"stream {info.name()!r}: unit(s) {sorted(chosen)} of the "
                            f"wrist channels; expected one of {sorted(UNIT_SCALES)}")
    unit = next(iter(chosen))
    if info.channel_format() in _INTEGER_FORMATS and UNIT_SCALES[unit] > 0.01:
        raise StreamRefused(f"stream {info.name()!r} sends integers (channel format "
                            f"{_INTEGER_FORMATS[info.channel_format()]}) in {unit}: whole "
                            "metres cannot hold a wrist; a wrist in integers needs "
                            "millimetres or centimetres")
    return StreamLayout(indices, UNIT_SCALES[unit], tuple(labels), unit)


def twin_note(name: str, other: pylsl.StreamInfo, chosen_source: str) -> str:
    """What a session says of a second stream named ``name`` (``other``), beside the one it
    reads (of source ``chosen_source``)."""
    return (f"another stream named {name!r} (source {other.source_id()!r} on "
            f"{other.hostname()}) is ignored; using source {chosen_source!r}: a leftover or "
            "second sender? Stop it")


class TwinWatch:
    """Watch, for a whole session, for streams named ``name`` other than those it knows (the
    one read, those read or refused before it): one of liblsl's continuous resolvers, read at
    most every :data:`TWIN_CHECK_S` (a read takes microseconds). A sender started after the
    session began, or one the first resolve did not list yet, is reported then."""

    def __init__(self, name: str, known=()):
        self.name = name
        self.known = set(known)
        self._resolver = pylsl.ContinuousResolver(prop="name", value=name)
        self._checked = time.monotonic()

    def new_twins(self, now: float | None = None) -> list[pylsl.StreamInfo]:
        """The streams of the name not known yet (each returned once, then known), when
        :data:`TWIN_CHECK_S` has passed since the last read (``now``: ``time.monotonic()``);
        else none."""
        now = time.monotonic() if now is None else now
        if now - self._checked < TWIN_CHECK_S:
            return []
        self._checked = now
        twins = [info for info in self._resolver.results() if info.uid() not in self.known]
        self.known.update(info.uid() for info in twins)
        return twins


def resolve_named(name: str, timeout_s: float, exclude_uid: str | None = None,
                  give_up: Callable[[], str | None] | None = None,
                  twin_wait_s: float = SECOND_SENDER_S
                  ) -> tuple[pylsl.StreamInfo, list[pylsl.StreamInfo]]:
    """The stream called ``name`` and every other stream of that name seen (a second sender
    is to be reported, :func:`twin_note`, not mixed in: the first found is used).
    ``exclude_uid``: a stream known to have vanished (liblsl may still list it for a while).
    ``give_up``: asked every :data:`RESOLVE_POLL_S` while waiting; a reason (str) ends the
    wait at once (a publisher that exited will never send the stream); None, the default,
    waits out ``timeout_s``.
    ``twin_wait_s``: how long (s) after the first stream is found the resolver is read on for
    a second (:data:`SECOND_SENDER_S`).

    One continuous resolver (liblsl's, in its own thread) is read every
    :data:`RESOLVE_POLL_S` (s), so that Ctrl-C and ``give_up`` end the wait at once and a
    stream is found as soon as liblsl sees it (about 0.5 s here). Separate resolves of 0.2 s,
    as this waited before, never saw a stream that liblsl answers for only after that long.

    Raises
    ------
    StreamNotFound
        None appeared within ``timeout_s``, or ``give_up`` gave a reason (the message).
    """
    resolver = pylsl.ContinuousResolver(prop="name", value=name)
    deadline = time.monotonic() + timeout_s
    found = []
    while not found:
        reason = give_up() if give_up is not None else None
        if reason is not None:
            raise StreamNotFound(reason)
        remaining = deadline - time.monotonic()
        if remaining <= 0.0:
            config = os.environ["LSLAPICFG"]
            raise StreamNotFound(f"no LSL stream named {name!r} appeared within {timeout_s:g} "
                                 f"s (this process's LSL configuration is LSLAPICFG={config}: "
                                 "a sender started without the same one may not be found)")
        time.sleep(min(remaining, RESOLVE_POLL_S))
        found = [info for info in resolver.results() if info.uid() != exclude_uid]
    # Give a second sender of the same name time to be listed too (a query wave later), read
    # in short sleeps so that Ctrl-C is handled at once.
    chosen = found[0]
    everyone = {info.uid(): info for info in found}
    waited_until = time.monotonic() + twin_wait_s
    while len(everyone) < 2 and (remaining := waited_until - time.monotonic()) > 0.0:
        time.sleep(min(remaining, RESOLVE_POLL_S))
        everyone.update((info.uid(), info) for info in resolver.results()
                        if info.uid() != exclude_uid)
    return chosen, [info for uid, info in everyone.items() if uid != chosen.uid()]
