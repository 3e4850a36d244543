"""Polhemus FASTRAK driver: a sans-I/O codec, a serial transport and a simulated tracker.

Importable on its own (it does not import streamprim). The pieces:

* :mod:`fastrak.outputlist` — output lists, data formats, units, record sizes;
* :mod:`fastrak.records` — :class:`Record`, :class:`Reply`, the status record;
* :mod:`fastrak.codec` — :class:`Decoder` (bytes -> records, resynchronising) and the
  encoders for records and commands;
* :mod:`fastrak.transport` — :class:`Fastrak` / :class:`AsyncFastrak`: open a port by path
  or URL, initialise the device step by step, stream, watchdog, reopen with backoff;
* :mod:`fastrak.emulator` — a simulated FASTRAK on a pseudo-terminal or at
  ``fastrak-sim://`` (registered with pyserial on import);
* :mod:`fastrak.capture` — the raw-capture file format.
"""

from fastrak.codec import Commands, Decoder, DecoderStats, RecordTable, encode_record
from fastrak.errors import (
    CaptureError,
    EncodeError,
    FastrakError,
    FaultSpecError,
    InitError,
    MotionError,
    OutputListError,
    PortError,
    ReplyError,
    TrackerClosedError,
)
from fastrak.outputlist import DEFAULT_OUTPUT_LIST, Format, OutputList, RecordFormat, Units
from fastrak.records import Record, Reply, StatusRecord
from fastrak.urlhandler import register as _register_url_handler

_register_url_handler()

__all__ = [
    "DEFAULT_OUTPUT_LIST",
    "CaptureError",
    "Commands",
    "Decoder",
    "DecoderStats",
    "EncodeError",
    "FastrakError",
    "FaultSpecError",
    "Format",
    "InitError",
    "MotionError",
    "OutputList",
    "OutputListError",
    "PortError",
    "Record",
    "RecordFormat",
    "RecordTable",
    "Reply",
    "ReplyError",
    "StatusRecord",
    "TrackerClosedError",
    "Units",
    "encode_record",
]
