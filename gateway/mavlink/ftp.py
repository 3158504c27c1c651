"""MAVFTP: there are no files here; every request is refused at once with FileNotFound.

A quick NAK matters: MAVProxy and QGroundControl try FTP for the parameter
file first and fall back to PARAM_REQUEST_LIST only when FTP answers no. The
op codes, header layout and error codes are pymavlink's own (``mavftp_op``,
``mavftp``).
"""

from __future__ import annotations

import struct

from pymavlink.mavftp_op import FTP_OP, OP_Ack, OP_Nack, OP_ResetSessions, OP_TerminateSession

from gateway.mavlink.responder import Request, Responder

_HEADER = struct.Struct("<HBBBBBBI")   # pymavlink's FTP_OP.pack layout (mavftp.HDR_Len bytes)
_PAYLOAD_LEN = 251                     # FILE_TRANSFER_PROTOCOL.payload


def parse_op(payload: bytes) -> FTP_OP:
    """A FILE_TRANSFER_PROTOCOL payload as pymavlink's FTP_OP."""
    seq, session, opcode, size, req_opcode, burst_complete, _pad, offset = _HEADER.unpack_from(payload)
    data = bytearray(payload[_HEADER.size:_HEADER.size + size])
    return FTP_OP(seq, session, opcode, size, req_opcode, burst_complete, offset, data)


class FtpProtocol:
    """Acknowledges session resets, refuses everything else with FileNotFound."""

    def __init__(self, responder: Responder) -> None:
        self.responder = responder
        self.handlers = {"FILE_TRANSFER_PROTOCOL": self.handle}

    def handle(self, request: Request) -> None:
        # pymavlink.mavftp (its error codes) pulls in mavutil: 40 ms of every start-up, for a request
        # that many ground stations never send
        from pymavlink import mavftp

        op = parse_op(bytes(request.msg.payload))
        if op.opcode in (OP_TerminateSession, OP_ResetSessions):
            reply = FTP_OP((op.seq + 1) & 0xFFFF, op.session, OP_Ack, 0, op.opcode, 0, 0, None)
        else:
            reply = FTP_OP((op.seq + 1) & 0xFFFF, op.session, OP_Nack, 1, op.opcode, 0, 0,
                           bytearray([mavftp.FtpError.FileNotFound]))
        payload = bytes(reply.pack()).ljust(_PAYLOAD_LEN, b"\0")
        self.responder.reply(request, self.responder.mav.file_transfer_protocol_encode(
            0, *request.sender, list(payload)))
