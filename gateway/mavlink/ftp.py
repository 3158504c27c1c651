"""MAVFTP, read-only, over a virtual folder of the gateway's own files (the component metadata).

Files are opened (OpenFileRO), read (ReadFile, BurstReadFile), listed
(ListDirectory of the folder) and checksummed (CalcFileCRC32); every other
path or operation is refused at once with FileNotFound. A quick NAK matters:
MAVProxy and QGroundControl try FTP for the parameter file first and fall back
to PARAM_REQUEST_LIST only when FTP answers no.

A burst read streams the file from the asked offset in packets of the full
239 bytes, then a NAK EndOfFile that completes the burst, as PX4 answers it
(which MAVSDK and pymavlink read). The packets go out a poll's budget at a
time (``pump``), so a download never holds the live loop. The op codes,
header layout and error codes are pymavlink's own (``mavftp_op``, ``mavftp``).
"""

from __future__ import annotations

import logging
import struct
import zlib
from collections import OrderedDict
from typing import Mapping

from pymavlink.mavftp_op import (
    FTP_OP,
    OP_Ack,
    OP_BurstReadFile,
    OP_CalcFileCRC32,
    OP_ListDirectory,
    OP_Nack,
    OP_OpenFileRO,
    OP_ReadFile,
    OP_ResetSessions,
    OP_TerminateSession,
)

from gateway.mavlink.responder import Request, Responder

log = logging.getLogger("imu-gateway")

_HEADER = struct.Struct("<HBBBBBBI")   # pymavlink's FTP_OP.pack layout (mavftp.HDR_Len bytes)
_PAYLOAD_LEN = 251                     # FILE_TRANSFER_PROTOCOL.payload
_DATA_LEN = _PAYLOAD_LEN - _HEADER.size
_MAX_SESSIONS = 8
# pymavlink.mavftp.FtpError's codes; that module pulls in mavutil (40 ms of every start-up) for a
# request many ground stations never send
_INVALID_SESSION, _END_OF_FILE, _FILE_NOT_FOUND = 4, 6, 10


def parse_op(payload: bytes) -> FTP_OP:
    """A FILE_TRANSFER_PROTOCOL payload as pymavlink's FTP_OP."""
    seq, session, opcode, size, req_opcode, burst_complete, _pad, offset = _HEADER.unpack_from(payload)
    data = bytearray(payload[_HEADER.size:_HEADER.size + size])
    return FTP_OP(seq, session, opcode, size, req_opcode, burst_complete, offset, data)


class FtpProtocol:
    """Serves ``files`` (path → bytes, all under one folder) read-only; refuses everything else."""

    def __init__(self, responder: Responder, files: Mapping[str, bytes] | None = None) -> None:
        self.responder = responder
        self.files = dict(files or {})
        self.folder = next(iter(self.files)).rsplit("/", 1)[0] if self.files else None
        self._sessions: dict[int, str] = {}       # session id → path
        # bursts in progress: session id → [request, path, next offset, next sequence number]
        self._bursts: OrderedDict[int, list] = OrderedDict()
        self.handlers = {"FILE_TRANSFER_PROTOCOL": self.handle}

    @property
    def streaming(self) -> bool:
        return bool(self._bursts)

    def handle(self, request: Request) -> None:
        op = parse_op(bytes(request.msg.payload))
        log.debug("MAVFTP from %s: op %d session %d seq %d offset %d size %d", request.endpoint.url, op.opcode,
                  op.session, op.seq, op.offset, op.size)
        handler = {OP_TerminateSession: self._terminate, OP_ResetSessions: self._reset,
                   OP_OpenFileRO: self._open, OP_ReadFile: self._read, OP_BurstReadFile: self._burst,
                   OP_ListDirectory: self._list, OP_CalcFileCRC32: self._crc}.get(op.opcode)
        if handler is None:
            self._nak(request, op, _FILE_NOT_FOUND)
        else:
            handler(request, op)

    # -- replies ------------------------------------------------------------------------------------

    def _send(self, request: Request, reply: FTP_OP) -> None:
        payload = bytes(reply.pack()).ljust(_PAYLOAD_LEN, b"\0")
        self.responder.reply(request, self.responder.mav.file_transfer_protocol_encode(
            0, *request.sender, list(payload)))

    def _ack(self, request: Request, op: FTP_OP, data: bytes = b"", offset: int = 0) -> None:
        self._send(request, FTP_OP((op.seq + 1) & 0xFFFF, op.session, OP_Ack, len(data), op.opcode, 0, offset,
                                   bytearray(data)))

    def _nak(self, request: Request, op: FTP_OP, error: int) -> None:
        self._send(request, FTP_OP((op.seq + 1) & 0xFFFF, op.session, OP_Nack, 1, op.opcode, 0, 0,
                                   bytearray([error])))

    @staticmethod
    def _path(op: FTP_OP) -> str:
        return bytes(op.payload or b"").split(b"\0")[0].decode("utf-8", "replace")

    # -- operations ---------------------------------------------------------------------------------

    def _terminate(self, request: Request, op: FTP_OP) -> None:
        self._sessions.pop(op.session, None)
        self._bursts.pop(op.session, None)
        self._ack(request, op)

    def _reset(self, request: Request, op: FTP_OP) -> None:
        self._sessions.clear()
        self._bursts.clear()
        self._ack(request, op)

    def _open(self, request: Request, op: FTP_OP) -> None:
        path = self._path(op)
        if path not in self.files:
            self._nak(request, op, _FILE_NOT_FOUND)
            return
        if len(self._sessions) >= _MAX_SESSIONS:
            # a client that went away without TerminateSession: its session is the oldest
            oldest = next(iter(self._sessions))
            del self._sessions[oldest]
            self._bursts.pop(oldest, None)
        # the lowest free id, so one client at a time always gets session 0, as from PX4 (whose one
        # session MAVSDK's client takes for granted in its reads)
        session = next(i for i in range(_MAX_SESSIONS) if i not in self._sessions)
        self._sessions[session] = path
        self._send(request, FTP_OP((op.seq + 1) & 0xFFFF, session, OP_Ack, 4, op.opcode, 0, 0,
                                   bytearray(struct.pack("<I", len(self.files[path])))))

    def _file(self, request: Request, op: FTP_OP) -> bytes | None:
        path = self._sessions.get(op.session)
        if path is None:
            self._nak(request, op, _INVALID_SESSION)
            return None
        return self.files[path]

    def _read(self, request: Request, op: FTP_OP) -> None:
        data = self._file(request, op)
        if data is None:
            return
        if op.offset >= len(data):
            self._nak(request, op, _END_OF_FILE)
            return
        self._ack(request, op, data[op.offset:op.offset + min(op.size or _DATA_LEN, _DATA_LEN)], op.offset)

    def _burst(self, request: Request, op: FTP_OP) -> None:
        if self._file(request, op) is not None:
            self._bursts[op.session] = [request, self._sessions[op.session], op.offset, (op.seq + 1) & 0xFFFF]

    def pump(self, budget: int) -> int:
        """Send up to ``budget`` packets of the bursts in progress, in turn; returns how many."""
        sent = 0
        while self._bursts and sent < budget:
            for session in list(self._bursts):
                request, path, offset, seq = self._bursts[session]
                data = self.files[path]
                if offset >= len(data):
                    self._send(request, FTP_OP(seq, session, OP_Nack, 1, OP_BurstReadFile, 1, offset,
                                               bytearray([_END_OF_FILE])))
                    del self._bursts[session]
                else:
                    chunk = data[offset:offset + _DATA_LEN]
                    self._send(request, FTP_OP(seq, session, OP_Ack, len(chunk), OP_BurstReadFile, 0, offset,
                                               bytearray(chunk)))
                    self._bursts[session][2:] = [offset + len(chunk), (seq + 1) & 0xFFFF]
                sent += 1
                if sent >= budget:
                    break
        return sent

    def _list(self, request: Request, op: FTP_OP) -> None:
        if self.folder is None or self._path(op).rstrip("/") != self.folder:
            self._nak(request, op, _FILE_NOT_FOUND)
            return
        entries = [f"F{path.rsplit('/', 1)[1]}\t{len(data)}".encode() + b"\0" for path, data in self.files.items()]
        if op.offset >= len(entries):
            self._nak(request, op, _END_OF_FILE)
            return
        listing = b""
        for entry in entries[op.offset:]:
            if len(listing) + len(entry) > _DATA_LEN:
                break
            listing += entry
        self._ack(request, op, listing, op.offset)

    def _crc(self, request: Request, op: FTP_OP) -> None:
        data = self.files.get(self._path(op))
        if data is None:
            self._nak(request, op, _FILE_NOT_FOUND)
        else:
            self._ack(request, op, struct.pack("<I", zlib.crc32(data)))
