# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled kernels of the transport: the lockstep frames' CRCs and MAVLink 2 signatures, and the wire's roundings.

:func:`finish` completes the frames :mod:`~sitl_bridge.transport.hil_frames` packs (header and
payload): each one's CRC and, on an authenticated link, its 13-byte MAVLink 2 signature block,
in one call and one new bytes object; :func:`frame_crc` is the same CRC for the decoders'
checks (MAVLink's ``crc_accumulate``, X.25/MCRF4XX, with the message's CRC extra; tested
against pymavlink's ``x25crc``). This module also owns the work of
:class:`~sitl_bridge.transport.signing.FrameSigner` (:class:`SignerCore`, which it extends;
its docstring says what the signatures are and which state they share): the signing that
:func:`finish` does, and the check of a received datagram's blocks in place, six SHA-256
signatures a lockstep step.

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
from cpython.bytearray cimport PyByteArray_AS_STRING, PyByteArray_GET_SIZE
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
#: :func:`finish` raises a signer's timestamps to the wall clock every this many calls (and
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

    cdef uint64_t _take_ts(self, int n):
        """The first of ``n`` timestamps for frames about to be signed (the link's, advanced by ``n``)."""
        cdef uint64_t ts = self._signing.timestamp, now
        if self._calls:
            self._calls -= 1
        else:
            self._calls = CLOCK_EVERY - 1
            now = self._now()
            if now > ts:
                ts = now
        self._signing.timestamp = ts + n
        return ts

    cdef void _sign(self, unsigned char* f, Py_ssize_t length, uint64_t ts) noexcept:
        """Write the signature block after the frame of ``length`` bytes (CRC included) at ``f``."""
        cdef SHA256_CTX ctx
        cdef unsigned char md[32]
        cdef int k
        f[length] = self._link_id
        for k in range(6):
            f[length + 1 + k] = (ts >> (8 * k)) & 0xFF
        ctx = self._keyed
        SHA256_Update(&ctx, f, length + 7)
        SHA256_Final(md, &ctx)
        memcpy(f + length + 7, md, 6)

    def restamp(self, bytes data not None):
        """``data`` (frames signed here) signed again with new timestamps, one more per frame, in place of the old blocks."""
        cdef Py_ssize_t i = 0, end, n = PyBytes_GET_SIZE(data), count = 0
        cdef const unsigned char* d = <const unsigned char*>PyBytes_AS_STRING(data)
        while i + 1 < n:
            end = i + FRAME_OVERHEAD + d[i + 1]
            if end + SIG_LEN > n or d[i] != MAGIC_V2 or d[i + 2] != IFLAG_SIGNED:
                raise ValueError("restamp takes signed frames packed here")
            count += 1
            i = end + SIG_LEN
        if i != n:
            raise ValueError("restamp takes signed frames packed here")
        self._calls = 0  # a re-send: the clock read (a receiver restarted meanwhile sees a fresh stream)
        cdef uint64_t ts = self._take_ts(count)
        out = PyBytes_FromStringAndSize(PyBytes_AS_STRING(data), n)
        cdef unsigned char* o = <unsigned char*>PyBytes_AS_STRING(out)
        i = 0
        while i < n:
            end = i + FRAME_OVERHEAD + o[i + 1]
            self._sign(o + i, end - i, ts)
            ts += 1
            i = end + SIG_LEN
        return out

    def verify(self, data):
        """True if ``data`` is a datagram of validly signed fresh frames of one stream, else False.

        Only the signature blocks are read (the frames' own layout and CRC are the decoder's);
        a datagram mixing streams is left to pymavlink (False). What passed is kept for
        :meth:`commit` (:attr:`pending`); nothing is recorded until then.
        """
        self._pending = False  # before anything can fail: a refused datagram leaves nothing to commit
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
        when the last :meth:`verify` failed or was already committed, and never a timestamp
        older than the one recorded (pymavlink's path may have recorded a newer frame since).
        """
        cdef PyObject* last
        if self._pending:
            self._pending = False
            last = PyDict_GetItem(self.streams, self._stream)
            if last is NULL or <uint64_t><object>last < self._pending_ts:
                self.streams[self._stream] = self._pending_ts


cdef inline unsigned int _crc_accumulate(unsigned char b, unsigned int crc) noexcept nogil:
    """One byte into the X.25 (MCRF4XX) CRC, MAVLink's ``crc_accumulate`` (``checksum.h``)."""
    cdef unsigned char tmp = b ^ <unsigned char>(crc & 0xFF)
    tmp ^= <unsigned char>(tmp << 4)
    return ((crc >> 8) ^ (<unsigned int>tmp << 8) ^ (<unsigned int>tmp << 3) ^ (tmp >> 4)) & 0xFFFF


#: Slicing-by-8 tables of :func:`_crc_accumulate`: ``_CRC_T[k][i]`` is byte ``i`` followed by
#: ``k`` zero bytes, from a zero register (built once at import from ``_crc_accumulate``).
cdef unsigned short _CRC_T[8][256]


cdef void _crc_tables() noexcept:
    cdef int i, k
    for i in range(256):
        _CRC_T[0][i] = _crc_accumulate(<unsigned char>i, 0)
    for k in range(1, 8):
        for i in range(256):
            _CRC_T[k][i] = (_CRC_T[k - 1][i] >> 8) ^ _CRC_T[0][_CRC_T[k - 1][i] & 0xFF]


_crc_tables()


cdef inline unsigned int _crc(const unsigned char* p, Py_ssize_t n, unsigned char extra) noexcept nogil:
    """MAVLink's CRC of ``n`` bytes at ``p`` (a frame after its magic byte), then the message's CRC extra.

    Eight bytes a table step (the register into the first two), then byte by byte: the
    same value as :func:`_crc_accumulate` over every byte (tested against pymavlink).
    """
    cdef unsigned int crc = 0xFFFF, c
    while n >= 8:
        c = crc ^ (p[0] | (<unsigned int>p[1] << 8))
        crc = (_CRC_T[7][c & 0xFF] ^ _CRC_T[6][c >> 8] ^ _CRC_T[5][p[2]] ^ _CRC_T[4][p[3]]
               ^ _CRC_T[3][p[4]] ^ _CRC_T[2][p[5]] ^ _CRC_T[1][p[6]] ^ _CRC_T[0][p[7]])
        p += 8
        n -= 8
    while n > 0:
        crc = _crc_accumulate(p[0], crc)
        p += 1
        n -= 1
    return _crc_accumulate(extra, crc)


def frame_crc(data, Py_ssize_t start, Py_ssize_t stop, int crc_extra):
    """MAVLink's CRC of ``data[start:stop]`` followed by ``crc_extra`` (a frame's CRC: from after the magic byte to the payload's end).

    ``data``: bytes, a bytearray or anything ``bytes()`` takes. ``start``/``stop`` out of range raise ValueError.
    """
    cdef const unsigned char* p
    cdef Py_ssize_t n
    if type(data) is bytes:
        p, n = <const unsigned char*>PyBytes_AS_STRING(data), PyBytes_GET_SIZE(data)
    elif type(data) is bytearray:
        p, n = <const unsigned char*>PyByteArray_AS_STRING(data), PyByteArray_GET_SIZE(data)
    else:
        data = bytes(data)
        p, n = <const unsigned char*>PyBytes_AS_STRING(data), PyBytes_GET_SIZE(data)
    if not 0 <= start <= stop <= n:
        raise ValueError("frame_crc: start/stop out of range")
    return _crc(p + start, stop - start, <unsigned char>crc_extra)


cdef inline Py_ssize_t _complete(unsigned char* o, bytes f, unsigned char extra, SignerCore signer, uint64_t ts):
    """Frame ``f`` (header and payload) copied to ``o`` with its CRC and, with ``signer``, its signature block; its length."""
    cdef Py_ssize_t n = PyBytes_GET_SIZE(f)
    cdef unsigned int crc
    memcpy(o, PyBytes_AS_STRING(f), n)
    crc = _crc(o + 1, n - 1, extra)
    o[n] = crc & 0xFF
    o[n + 1] = crc >> 8
    if signer is None:
        return n + 2
    signer._sign(o, n + 2, ts)
    return n + 2 + SIG_LEN


def finish(SignerCore signer, bytes f1 not None, int extra1, bytes f2=None, int extra2=0):
    """One or two MAVLink 2 frames (header and payload) completed: each one's CRC, and with ``signer`` its signature block.

    The frames' signed flag must say whether ``signer`` is given (the packers write it); the
    CRC is over the frame after its magic byte and the message's CRC extra (``extra1``,
    ``extra2``). Returns the datagram: the frames one after the other.
    """
    cdef Py_ssize_t n1 = PyBytes_GET_SIZE(f1), n2 = 0, tail = 0 if signer is None else SIG_LEN
    cdef uint64_t ts = 0
    if f2 is not None:
        n2 = PyBytes_GET_SIZE(f2)
    if n1 < 10 or (f2 is not None and n2 < 10):
        raise ValueError("finish takes frames of a header and a payload")
    if (PyBytes_AS_STRING(f1)[2] != 0) != (signer is not None) or (
            f2 is not None and (PyBytes_AS_STRING(f2)[2] != 0) != (signer is not None)):
        raise ValueError("finish: a frame's signed flag must say whether a signer is given")
    out = PyBytes_FromStringAndSize(NULL, n1 + 2 + tail + (0 if f2 is None else n2 + 2 + tail))
    cdef unsigned char* o = <unsigned char*>PyBytes_AS_STRING(out)
    if signer is not None:
        ts = signer._take_ts(1 if f2 is None else 2)
    o += _complete(o, f1, <unsigned char>extra1, signer, ts)
    if f2 is not None:
        _complete(o, f2, <unsigned char>extra2, signer, ts + 1)
    return out
