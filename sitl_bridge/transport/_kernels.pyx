# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled kernels of the transport: the simulator link's MAVLink 2 signatures, and the wire's roundings.

This module owns the work of :class:`~sitl_bridge.transport.signing.FrameSigner`
(:class:`SignerCore`, which it extends; its docstring says what the signatures are and which
state they share): it puts the 13-byte
MAVLink 2 signature block on frames packed by :mod:`~sitl_bridge.transport.hil_frames` and
checks the blocks of a received datagram in place, six SHA-256 signatures a lockstep step.

The hash is OpenSSL's SHA-256 (``libcrypto``, the library CPython's :mod:`hashlib` uses), called
from C: its block function uses the CPU's SHA extensions where there are some, and no
interpreter work surrounds it. Byte for byte what pymavlink signs and accepts
(``tests/transport/test_sim_link_auth.py``).

:func:`wire_round`, :func:`wire_cm_s` and :func:`wire_vd_alt` are the integer round trips of
the MAVLink encodings done in doubles (re-exported by :mod:`sitl_bridge.transport.codec`, whose
in-process quantisation and controller view call them every step): the same values as the
integer conversions, bit for bit (``tests/transport/test_codec.py``, the reference traces).
Cython, compiled at install by ``hatch_build.py`` (no fused multiply-add, no fast-math).
"""

from cpython.bytes cimport PyBytes_AS_STRING, PyBytes_FromStringAndSize, PyBytes_GET_SIZE
from cpython.dict cimport PyDict_GetItem
from cpython.object cimport PyObject
from libc.stdint cimport uint64_t
from libc.string cimport memcpy
from posix.time cimport CLOCK_REALTIME, clock_gettime, timespec

#: ``x + 1.5 * 2**52 - 1.5 * 2**52`` rounds a double of magnitude below 2**51 to an integer, half to even.
cdef double _ROUND_MAGIC = 1.5 * 4503599627370496.0
cdef double _ROUND_LIMIT = 2251799813685248.0
_round = round


cpdef double wire_round(double x) except? -1.0:
    """``round(x)`` as a float: ``(x + 1.5 * 2**52) - 1.5 * 2**52`` where ``|x| < 2**51``.

    The float addition rounds half to even exactly as ``round`` does and the integral float
    multiplies as the int would (NaN, inf and larger values go through ``round`` and fail or
    convert as on the wire).
    """
    if -_ROUND_LIMIT < x < _ROUND_LIMIT:
        return (x + _ROUND_MAGIC) - _ROUND_MAGIC
    return <double>_round(x)


cpdef double wire_cm_s(double v_m_s) noexcept:
    """A velocity after int16 cm/s and back (``m_s_to_cm_s``, ``cm_s_to_m_s``), m/s: saturated, NaN -> 0."""
    cdef double x = v_m_s * 100.0
    if x != x:
        return 0.0
    if x >= 32767.0:
        return 32767.0 * 0.01
    if x <= -32768.0:
        return -32768.0 * 0.01
    return ((x + _ROUND_MAGIC) - _ROUND_MAGIC) * 0.01


def wire_vd_alt(double vd_m_s, double alt_m, double home_alt_m):
    """The down velocity (m/s) and the height (m) as a controller reads them after the wire.

    Through int16 cm/s and int32 mm AMSL (``home_alt_m`` above sea level) and back, in doubles:
    the last two values of ``codec.controller_view``.
    """
    return wire_cm_s(vd_m_s), wire_round((home_alt_m + alt_m) * 1000.0) * 1e-3 - home_alt_m


cdef extern from *:
    """
    #define OPENSSL_SUPPRESS_DEPRECATED 1
    #include <openssl/crypto.h>
    #include <openssl/sha.h>
    """
    ctypedef struct SHA256_CTX:
        pass
    int SHA256_Init(SHA256_CTX* c) nogil
    int SHA256_Update(SHA256_CTX* c, const void* data, size_t n) nogil
    int SHA256_Final(unsigned char* md, SHA256_CTX* c) nogil
    int CRYPTO_memcmp(const void* a, const void* b, size_t n) nogil

#: MAVLink 2 magic and the signed incompatibility flag (header bytes 0 and 2).
DEF MAGIC_V2 = 0xFD
DEF IFLAG_SIGNED = 0x01
#: Bytes of the signature block after the CRC: link id, 48-bit timestamp, 48-bit signature.
DEF SIG_LEN = 13
#: A frame's header and CRC, payload apart.
DEF FRAME_OVERHEAD = 12

SIGNATURE_LEN = SIG_LEN
SIGNED_FLAG = IFLAG_SIGNED
#: :meth:`SignerCore.seal` raises its timestamps to the wall clock every this many calls (and
#: on every :meth:`SignerCore.restamp`): between, one more per frame, so the timestamps only
#: grow (a receiver that knows the stream needs no more).
CLOCK_EVERY = 64


cdef inline uint64_t _read_ts(const unsigned char* p) noexcept nogil:
    """The 48-bit little-endian timestamp at ``p``."""
    cdef uint64_t ts = 0
    cdef int k
    for k in range(5, -1, -1):
        ts = (ts << 8) | p[k]
    return ts


cdef class SignerCore:
    """The signatures of :class:`~sitl_bridge.transport.signing.FrameSigner` (which says what they are).

    Parameters
    ----------
    mav : pymavlink ``MAVLink``
        The link's codec, with signing installed: its key, link id, outgoing timestamp and
        streams are the ones used (``mav.signing``, shared with pymavlink's own signing).
    epoch_s : float
        The signing epoch, Unix time s (MAVLink's: 2015-01-01).
    new_stream_window_s : float
        How old the first frame of a stream not seen before may be, s.
    """

    cdef SHA256_CTX _keyed
    cdef object _signing
    #: The link's pymavlink stream timestamps (``mav.signing.stream_timestamps``), held: one dict.
    cdef readonly dict streams
    cdef unsigned char _link_id
    cdef int _calls
    cdef double _epoch_s
    cdef uint64_t _window
    #: The last stream verified, (link id << 16 | system << 8 | component) or -1, and its key tuple.
    cdef long _stream_code
    cdef tuple _stream
    #: What :meth:`verify` passed last and :meth:`commit` records (the last frame's timestamp).
    cdef uint64_t _pending_ts
    cdef bint _pending

    def __cinit__(self, mav, double epoch_s, double new_stream_window_s):
        cdef bytes key = bytes(mav.signing.secret_key)
        self._signing = mav.signing
        self.streams = mav.signing.stream_timestamps
        self._stream_code = -1
        self._stream = None
        self._pending = False
        # SHA-256 fed with the key: each signature is a copy of it fed with the frame.
        SHA256_Init(&self._keyed)
        SHA256_Update(&self._keyed, PyBytes_AS_STRING(key), PyBytes_GET_SIZE(key))
        self._link_id = <unsigned char>int(mav.signing.link_id)
        self._calls = 0
        self._epoch_s = epoch_s
        self._window = <uint64_t>(new_stream_window_s * 1e5)

    cdef uint64_t _now(self) noexcept:
        """The wall clock in signing units (10 us since the epoch)."""
        cdef timespec t
        clock_gettime(CLOCK_REALTIME, &t)
        return <uint64_t>(((<double>t.tv_sec + <double>t.tv_nsec * 1e-9) - self._epoch_s) * 1e5)

    cdef bytes _seal(self, tuple frames):
        cdef Py_ssize_t total = 0, pos = 0, length
        cdef object f
        cdef bytes fb
        cdef SHA256_CTX ctx
        cdef unsigned char md[32]
        cdef uint64_t ts, now
        cdef int k
        for f in frames:
            if type(f) is not bytes:
                raise TypeError("seal takes bytes frames")
            total += PyBytes_GET_SIZE(f) + SIG_LEN
        ts = self._signing.timestamp
        if self._calls:
            self._calls -= 1
        else:
            self._calls = CLOCK_EVERY - 1
            now = self._now()
            if now > ts:
                ts = now
        out = PyBytes_FromStringAndSize(NULL, total)
        cdef unsigned char* o = <unsigned char*>PyBytes_AS_STRING(out)
        for f in frames:
            fb = <bytes>f
            length = PyBytes_GET_SIZE(fb)
            memcpy(o + pos, PyBytes_AS_STRING(fb), length)
            pos += length
            o[pos] = self._link_id
            for k in range(6):
                o[pos + 1 + k] = (ts >> (8 * k)) & 0xFF
            ctx = self._keyed
            SHA256_Update(&ctx, o + pos - length, length + 7)
            SHA256_Final(md, &ctx)
            memcpy(o + pos + 7, md, 6)
            pos += SIG_LEN
            ts += 1
        self._signing.timestamp = ts
        return out

    def seal(self, *frames):
        """Whole MAVLink 2 frames (signed flag set, CRC over it) with their signature blocks, one datagram.

        One timestamp per frame, in order.
        """
        return self._seal(frames)

    def restamp(self, bytes data):
        """``data`` (frames :meth:`seal` gave) sealed again with new timestamps."""
        cdef list frames = []
        cdef Py_ssize_t i = 0, end, n = PyBytes_GET_SIZE(data)
        cdef const unsigned char* d = <const unsigned char*>PyBytes_AS_STRING(data)
        while i + 1 < n:
            end = i + FRAME_OVERHEAD + d[i + 1]
            if end > n:
                raise ValueError("restamp takes what seal gave")
            frames.append(data[i:end])
            i = end + SIG_LEN
        self._calls = 0  # a re-send: the clock read (a receiver restarted meanwhile sees a fresh stream)
        return self._seal(tuple(frames))

    def verify(self, data):
        """True if ``data`` is a datagram of validly signed fresh frames of one stream, else False.

        Only the signature blocks are read (the frames' own layout and CRC are the decoder's);
        a datagram mixing streams is left to pymavlink (False). What passed is kept for
        :meth:`commit` (:attr:`pending`); nothing is recorded until then.
        """
        if type(data) is not bytes:
            data = bytes(data)
        cdef Py_ssize_t n = PyBytes_GET_SIZE(data), i = 0, end, stop
        cdef const unsigned char* d = <const unsigned char*>PyBytes_AS_STRING(data)
        cdef SHA256_CTX ctx
        cdef unsigned char md[32]
        cdef unsigned char link_id = 0, sysid = 0, compid = 0
        cdef uint64_t ts = 0, first_ts = 0, now, signed_now
        cdef bint first = True
        cdef long code
        cdef PyObject* last
        self._pending = False
        if n < FRAME_OVERHEAD + SIG_LEN:
            return False
        while i < n:
            if n - i < FRAME_OVERHEAD + SIG_LEN or d[i] != MAGIC_V2 or d[i + 2] != IFLAG_SIGNED:
                return False
            end = i + FRAME_OVERHEAD + d[i + 1]
            stop = end + SIG_LEN
            if stop > n:
                return False
            ctx = self._keyed
            SHA256_Update(&ctx, d + i, end + 7 - i)
            SHA256_Final(md, &ctx)
            if CRYPTO_memcmp(md, d + end + 7, 6) != 0:
                return False
            if first:
                link_id, sysid, compid = d[end], d[i + 5], d[i + 6]
                ts = first_ts = _read_ts(d + end + 1)
                first = False
            else:
                now = _read_ts(d + end + 1)
                if now <= ts or d[end] != link_id or d[i + 5] != sysid or d[i + 6] != compid:
                    return False
                ts = now
            i = stop
        code = (<long>link_id << 16) | (<long>sysid << 8) | compid
        if code != self._stream_code:  # the key tuple made once a stream, not every step
            self._stream = (link_id, sysid, compid)
            self._stream_code = code
        last = PyDict_GetItem(self.streams, self._stream)
        if last is NULL:
            signed_now = self._signing.timestamp
            now = self._now()
            if now > signed_now:
                signed_now = now
            if first_ts + self._window < signed_now:
                return False
        elif first_ts <= <uint64_t><object>last:
            return False
        self._pending_ts = ts
        self._pending = True
        return True

    @property
    def pending(self):
        """``(stream, timestamp)`` that the last :meth:`verify` passed and :meth:`commit` would record, or None.

        ``stream`` is (link id, system, component), ``timestamp`` the datagram's last frame's.
        """
        return (self._stream, self._pending_ts) if self._pending else None

    def commit(self):
        """Record what the last :meth:`verify` passed: the frames were used (a later copy is a replay).

        Into the link's stream timestamps (:attr:`streams`, pymavlink's own dict); nothing
        when the last :meth:`verify` failed or was already committed.
        """
        if self._pending:
            self._pending = False
            self.streams[self._stream] = self._pending_ts
