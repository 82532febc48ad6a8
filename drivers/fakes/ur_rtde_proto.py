"""RTDE wire protocol for the fake UR controller (server side; facts/drivers.md §2.2).

TCP, big-endian. A packet is ``uint16 size`` (header included) + ``uint8 type`` + payload.
Variable types follow UR's RTDE guide (``record_configuration.xml`` names); ur_rtde ignores
the type strings we reply with and decodes by its own name table, so these must be the
standard ones. Names this table does not know are answered ``NOT_FOUND``.
"""

from __future__ import annotations

import re
import socket
import struct

from agrt.errors import DriverError

HEADER = struct.Struct(">HB")
V_PROTOCOL, V_CONTROLLER, TEXT_MESSAGE = ord("V"), ord("v"), ord("M")
DATA, SETUP_OUTPUTS, SETUP_INPUTS, START, PAUSE = ord("U"), ord("O"), ord("I"), ord("S"), ord("P")

# RTDE type name -> struct format (without the byte-order prefix).
TYPE_FORMATS = {"DOUBLE": "d", "INT32": "i", "UINT32": "I", "UINT64": "Q", "UINT8": "B", "BOOL": "?",
                "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I"}

_VECTOR6D = {
    "target_q", "target_qd", "target_qdd", "target_current", "target_moment", "actual_q", "actual_qd",
    "actual_current", "actual_current_as_torque", "joint_control_output", "actual_TCP_pose",
    "actual_TCP_speed", "actual_TCP_force", "target_TCP_pose", "target_TCP_speed", "joint_temperatures",
    "actual_joint_voltage", "ft_raw_wrench", "payload_inertia", "external_force_torque",
}
_DOUBLE = {
    "timestamp", "actual_execution_time", "speed_scaling", "target_speed_fraction", "actual_momentum",
    "actual_main_voltage", "actual_robot_voltage", "actual_robot_current", "standard_analog_input0",
    "standard_analog_input1", "standard_analog_output0", "standard_analog_output1", "payload",
}
_FIXED = {
    **{n: "VECTOR6D" for n in _VECTOR6D}, **{n: "DOUBLE" for n in _DOUBLE},
    "actual_tool_accelerometer": "VECTOR3D", "payload_cog": "VECTOR3D", "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D", "robot_mode": "INT32", "safety_mode": "INT32", "safety_status": "INT32",
    "joint_mode": "VECTOR6INT32", "runtime_state": "UINT32", "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32", "actual_digital_input_bits": "UINT64", "actual_digital_output_bits": "UINT64",
    "output_bit_registers0_to_31": "UINT32", "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
}
_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")


def variable_type(name: str) -> str:
    """RTDE type of a variable name, or ``NOT_FOUND``."""
    if name in _FIXED:
        return _FIXED[name]
    m = _REGISTER.match(name)
    if m is None:
        return "NOT_FOUND"
    kind, idx = m.group(2), int(m.group(3))
    if kind == "bit":
        return "BOOL" if 64 <= idx <= 127 else "NOT_FOUND"
    return ("INT32" if kind == "int" else "DOUBLE") if idx <= 47 else "NOT_FOUND"


class Recipe:
    """Names, types and the struct that packs one data package of them."""

    def __init__(self, recipe_id: int, names: list[str]):
        self.id, self.names = recipe_id, names
        self.types = [variable_type(n) for n in names]
        self.missing = [n for n, t in zip(names, self.types) if t == "NOT_FOUND"]
        fmt = "".join(TYPE_FORMATS[t] for t in self.types if t != "NOT_FOUND")
        self.struct = struct.Struct(">B" + fmt)

    def reply(self) -> bytes:
        return bytes([self.id]) + ",".join(self.types).encode()

    def pack(self, values: dict) -> bytes:
        """One U payload; ``values`` maps every (found) name to a scalar or a sequence."""
        flat: list = [self.id]
        for n, t in zip(self.names, self.types):
            if t == "NOT_FOUND":
                continue
            v = values.get(n)
            if v is None:  # a variable the fake does not model: zeros of its type
                fmt = TYPE_FORMATS[t]
                v = [0] * int(fmt[0]) if fmt[0].isdigit() else 0
            flat.extend(v) if t.startswith("VECTOR") else flat.append(v)
        return self.struct.pack(*flat)

    def unpack(self, payload: bytes) -> dict:
        if len(payload) != self.struct.size:
            raise DriverError(f"RTDE input recipe {self.id}: data package of {len(payload)} bytes, "
                              f"recipe needs {self.struct.size}")
        flat = list(self.struct.unpack(payload))[1:]
        out, i = {}, 0
        for n, t in zip(self.names, self.types):
            if t == "NOT_FOUND":
                continue
            k = int(TYPE_FORMATS[t][0]) if TYPE_FORMATS[t][0].isdigit() else 1
            out[n] = flat[i] if k == 1 else flat[i:i + k]
            i += k
        return out


def parse_names(payload: bytes) -> list[str]:
    """Comma-joined names; ur_rtde sends a trailing comma."""
    return [n for n in payload.decode("ascii", errors="replace").split(",") if n]


def packet(ptype: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), ptype) + payload


def recv_exact(sock: socket.socket, n: int) -> bytes | None:
    """Exactly ``n`` bytes, or None when the peer closed."""
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def recv_packet(sock: socket.socket) -> tuple[int, bytes] | None:
    """(type, payload) of the next packet, or None when the peer closed."""
    head = recv_exact(sock, HEADER.size)
    if head is None:
        return None
    size, ptype = HEADER.unpack(head)
    if size < HEADER.size:
        raise DriverError(f"RTDE packet header says size {size} < {HEADER.size}")
    payload = recv_exact(sock, size - HEADER.size)
    return None if payload is None else (ptype, payload)
