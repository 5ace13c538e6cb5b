"""Client of the pmp policy server (`pmp serve`), protocol version 1.

Needs only the Python standard library and NumPy (Debian: python3-numpy). The wire format is
described in evaluate/SERVE_PROTOCOL.md.

    from pmp_client import PolicyClient

    with PolicyClient("127.0.0.1", 7321) as policy:
        meta = policy.metadata          # cameras, sizes, action_dim, horizon, ...
        actions, info = policy.act(
            cameras={"static": {"rgb": rgb,            # uint8 (H, W, 3)
                                "depth": depth_mm,     # uint16 (H, W) or float32 metres
                                "depth_scale": 0.001,  # metres per uint16 unit
                                "K": K,                # (3, 3) pinhole intrinsics, pixels
                                "camera_to_world": T}},  # (4, 4), OpenCV camera axes
            state=state,                # float32 (state_dim,)
            instruction="open the drawer",
            seed=0)                     # fixes the diffusion noise: same seed, same chunk
        # actions: float32 (horizon, action_dim) in dataset units; info["timing"] in ms
"""

import json
import socket
import struct
import time

import numpy as np

PROTOCOL_VERSION = 1
MAGIC = b"PMPS"
PREFIX = struct.Struct("<4sHHIIQ")  # magic, version, kind, header bytes, reserved, payload bytes
ALIGN = 8

METADATA_REQUEST, ACT_REQUEST, PING = 1, 2, 3
METADATA, ACTIONS, PONG, ERROR = 0x81, 0x82, 0x83, 0xFF

# NumPy dtype names are the protocol's dtype names.
DTYPES = ("uint8", "uint16", "int16", "int32", "int64", "float16", "float32", "float64")


class ServerError(RuntimeError):
    """An error reply: .code (e.g. "bad_request") and .fatal (the server closed the connection)."""

    def __init__(self, code, message, fatal):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.fatal = fatal


def _padding(n):
    return (-n) % ALIGN


def encode_frame(kind, header, arrays=()):
    """Bytes pieces of one frame: header dict plus [(name, ndarray)] arrays (sent in order)."""
    header = dict(header)
    pieces = []
    payload = 0
    if arrays:
        specs = []
        for name, a in arrays:
            a = np.ascontiguousarray(a)
            if a.dtype.name not in DTYPES:
                raise TypeError(f"array '{name}': dtype {a.dtype} is not one of {DTYPES}")
            a = a.astype(a.dtype.newbyteorder("<"), copy=False)
            specs.append({"name": name, "dtype": a.dtype.name, "shape": list(a.shape)})
            data = memoryview(a).cast("B")
            pieces.append(data)
            pad = _padding(len(data))
            if pad:
                pieces.append(b"\0" * pad)
            payload += len(data) + pad
        header["arrays"] = specs
    head = json.dumps(header, separators=(",", ":")).encode()
    prefix = PREFIX.pack(MAGIC, PROTOCOL_VERSION, kind, len(head), 0, payload)
    return [prefix, head] + pieces


def decode_arrays(header, payload):
    """{name: ndarray} views of a reply payload."""
    out = {}
    at = 0
    for spec in header.get("arrays", []):
        dtype = np.dtype(spec["dtype"]).newbyteorder("<")
        count = int(np.prod(spec["shape"], dtype=np.int64))
        nbytes = count * dtype.itemsize
        if at + nbytes > len(payload):
            raise RuntimeError(f"reply array '{spec['name']}' runs past the payload")
        out[spec["name"]] = np.frombuffer(payload, dtype, count, at).reshape(spec["shape"])
        at += nbytes + _padding(nbytes)
    return out


class PolicyClient:
    """One connection to a policy server. Not thread-safe: use one client per thread."""

    def __init__(self, host="127.0.0.1", port=7321, token=None, timeout=60.0):
        self.host, self.port, self.token, self.timeout = host, port, token, timeout
        self._sock = None
        self._next_id = 1
        reply = self._request(METADATA_REQUEST, {}, expect=METADATA)
        if reply[0].get("protocol") != PROTOCOL_VERSION:
            raise RuntimeError(f"server speaks protocol {reply[0].get('protocol')}")
        self.server = reply[0].get("server", {})
        self.metadata = reply[0]["metadata"]

    # -- connection -------------------------------------------------------------------------
    def _connect(self):
        self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def close(self):
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _recv_exact(self, n):
        buf = bytearray(n)
        view = memoryview(buf)
        got = 0
        while got < n:
            k = self._sock.recv_into(view[got:], n - got)
            if k == 0:
                raise ConnectionError("the policy server closed the connection")
            got += k
        return buf

    def send_frame(self, pieces):
        """Sends raw frame pieces and returns the reply (kind, header, payload); errors are
        returned, not raised. For tests and tools that speak the protocol directly."""
        if self._sock is None:
            self._connect()
        try:
            self._sock.sendall(b"".join(pieces))
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server may have answered (e.g. too_large) before closing; read it
        try:
            magic, version, kind, hlen, _, plen = PREFIX.unpack(self._recv_exact(PREFIX.size))
            if magic != MAGIC:
                raise RuntimeError("the reply is not a pmp serve frame")
            header = json.loads(self._recv_exact(hlen))
            payload = bytes(self._recv_exact(plen))
        except Exception:
            self.close()
            raise
        if kind == ERROR and header.get("fatal"):
            self.close()
        return kind, header, payload

    def _request(self, kind, header, arrays=(), expect=None):
        header = dict(header, id=self._next_id)
        self._next_id += 1
        if self.token:
            header["token"] = self.token
        kind_r, head, payload = self.send_frame(encode_frame(kind, header, arrays))
        if kind_r == ERROR:
            raise ServerError(head.get("code"), head.get("message"), head.get("fatal", False))
        if expect is not None and kind_r != expect:
            raise RuntimeError(f"unexpected reply kind {kind_r:#x}")
        return head, payload

    # -- requests ---------------------------------------------------------------------------
    def ping(self):
        """Round trip of an empty request, seconds (the transport without the model)."""
        t0 = time.perf_counter()
        self._request(PING, {}, expect=PONG)
        return time.perf_counter() - t0

    def act(self, cameras, state=None, instruction=None, embedding=None, extra=None, seed=None):
        """Asks for an action chunk.

        cameras: {name: {"rgb": uint8 (H, W, 3), "depth": float32 metres or uint16 (H, W),
                  "depth_scale": metres per uint16 unit, "K": (3, 3), "camera_to_world": (4, 4),
                  "convention": "opencv" | "opengl", "pointmap": float32 (H, W, 3) metres}};
                  send rgb plus depth+K+camera_to_world (the server computes point maps as in
                  training) or a ready pointmap.
        state: (state_dim,) in dataset units (the server normalises it).
        instruction: the instruction text; embedding: float32 (dim,) for stored-embedding
        policies. extra: {key: array}, e.g. {"pointcloud": (N, 3)} for point-cloud policies.
        seed: the DDIM noise seed (int >= 0); None lets the server choose (reported back).
        Returns (actions float32 (horizon, action_dim), info) with info["seed"],
        info["timing"] (server milliseconds) and info["round_trip_ms"].
        """
        header = {"cameras": {}}
        arrays = []
        for name, cam in cameras.items():
            entry = {}
            if "K" in cam:
                entry["K"] = np.asarray(cam["K"], dtype=np.float64).reshape(9).tolist()
                entry["convention"] = cam.get("convention", "opencv")
            if "camera_to_world" in cam:
                pose = np.asarray(cam["camera_to_world"], dtype=np.float64)
                entry["camera_to_world"] = pose.reshape(16).tolist()
            if "depth_scale" in cam:
                entry["depth_scale"] = float(cam["depth_scale"])
            header["cameras"][name] = entry
            for kind in ("rgb", "depth", "pointmap"):
                if cam.get(kind) is not None:
                    arrays.append((f"{kind}/{name}", np.asarray(cam[kind])))
        if state is not None:
            arrays.append(("state", np.asarray(state, dtype=np.float32)))
        if embedding is not None:
            arrays.append(("language_embedding", np.asarray(embedding, dtype=np.float32)))
        for key, value in (extra or {}).items():
            arrays.append((key, np.asarray(value)))
        if instruction:
            header["instruction"] = instruction
        if seed is not None:
            header["seed"] = int(seed)
        t0 = time.perf_counter()
        head, payload = self._request(ACT_REQUEST, header, arrays, expect=ACTIONS)
        rtt = (time.perf_counter() - t0) * 1e3
        actions = decode_arrays(head, payload)["actions"].copy()
        info = {"seed": head.get("seed"), "timing": head.get("timing", {}),
                "round_trip_ms": rtt, "checkpoint_step": head.get("checkpoint_step")}
        return actions, info
