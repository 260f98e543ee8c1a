"""The segment search's interval test (``uncertainty.search.lines._open``) as one compiled loop.

The test looks at every output and instant of every interval: whether its
midpoint is off the mean of its ends by more than the tolerance, and whether
its values come within reach of a bound there.  In numpy that is some thirty
passes over arrays of intervals x outputs x instants; this loop makes one,
and stops at an interval's first entry that keeps it open.  It performs the
same single-precision operations in the same order as the numpy version
(built without fused multiply-adds or fast math), so both decide alike; the
numpy version remains where no C compiler is available.
"""

import ctypes
import functools

import numpy as np

from uncertainty.simulation import lanes

SOURCE = r"""
/* The interval test of uncertainty/search/lines.py (_open), one pass. */
static inline float minimum(float a, float b) { return a < b ? a : b; }
static inline float maximum(float a, float b) { return a > b ? a : b; }

void segment_open(long long n, long long n_out, long long n_t, long long n_alpha,
                  const float *y_left, const float *y_middle, const float *y_right,
                  const float *scale, const float *bounds, const unsigned char *inside,
                  const unsigned char *lower_outputs, float tolerance, float reach, float max_reach,
                  const float *parent_offset, float smooth_ratio, float smooth_below, unsigned char *result)
{
    for (long long i = 0; i < n; ++i) {
        unsigned char open = 0;
        for (long long o = 0; o < n_out && !open; ++o) {
            const float s = scale[o];
            const float threshold = tolerance * s;
            const long long row = (i * n_out + o) * n_t;
            for (long long k = 0; k < n_t && !open; ++k) {
                const float l = y_left[row + k], m = y_middle[row + k], r = y_right[row + k];
                float offset = l + r;
                offset *= 0.5f;
                offset = m - offset;
                offset = offset < 0 ? -offset : offset;
                if (!(offset > threshold))
                    continue;
                const float deviation = offset / s;
                if (parent_offset && offset * smooth_ratio < parent_offset[row + k] && deviation < smooth_below)
                    continue;
                const float margin = (minimum(reach * deviation, max_reach) + tolerance) * s;
                const float upper = maximum(maximum(l, r), m) + margin;
                const float lower = minimum(minimum(l, r), m) - margin;
                for (long long a = 0; a < n_alpha; ++a) {
                    if (!inside[i * n_alpha + a])
                        continue;
                    const float *bound = bounds + ((a * n_out + o) * n_t + k) * 2;
                    if (upper >= bound[1] || (lower_outputs[o] && lower <= bound[0])) {
                        open = 1;
                        break;
                    }
                }
            }
        }
        result[i] = open;
    }
}
"""

_INT = ctypes.c_longlong
_POINTER = ctypes.c_void_p


#: The library's name in the cache.
NAME = "segment_open"


def built():
    """Whether the cache holds the library (or no compiler could build it: nothing to build)."""
    cc = lanes.compiler()
    return cc is None or lanes._library_path(NAME, SOURCE, lanes.PORTABLE_FLAGS, lanes.PORTABLE_LIBRARIES, cc).exists()


def prebuild():
    """Build the library into the cache (the compiler alone: several builds can run side by side in threads)."""
    lanes._compile(NAME, SOURCE, lanes.PORTABLE_FLAGS, lanes.PORTABLE_LIBRARIES, None)


@functools.lru_cache(maxsize=1)
def _function():
    """The compiled ``segment_open``, or None when it cannot be built."""
    library, _ = lanes._compile(NAME, SOURCE, lanes.PORTABLE_FLAGS, lanes.PORTABLE_LIBRARIES, None)
    if library is None:
        return None
    function = ctypes.CDLL(str(library)).segment_open
    function.restype = None
    function.argtypes = [_INT] * 4 + [_POINTER] * 7 + [ctypes.c_float] * 3 + [_POINTER] + [ctypes.c_float] * 2 \
        + [_POINTER]
    return function


def available():
    """Whether the compiled test can be used."""
    return _function() is not None


def segment_open(y_left, y_middle, y_right, scale, bounds, inside, lower_outputs, tolerance, reach, max_reach,
                 parent_offset=None, smooth_ratio=1.0, smooth_below=0.0):
    """(n,) bool: the intervals to split (``uncertainty.search.lines._open``), by the compiled loop.

    Parameters
    ----------
    y_left, y_middle, y_right : ndarray (n, n_outputs, n_instants), float32
    scale : ndarray (n_outputs,), float32
    bounds : ndarray (n_alpha, n_outputs, n_instants, 2), float32
    inside : ndarray (n, n_alpha) of bool
    lower_outputs : ndarray (n_outputs,) of bool
    tolerance, reach, max_reach : float
    parent_offset : ndarray (n, n_outputs, n_instants), float32, optional
        The midpoint offsets of the intervals' parents; with ``smooth_ratio``
        and ``smooth_below``, the test of smooth entries (``uncertainty.search.lines._open``).
    smooth_ratio, smooth_below : float
    """
    arrays = [np.ascontiguousarray(array, dtype=np.float32) for array in (y_left, y_middle, y_right, scale, bounds)]
    flags = [np.ascontiguousarray(array, dtype=np.uint8) for array in (inside, lower_outputs)]
    n, n_out, n_t = arrays[0].shape
    parent = None if parent_offset is None else np.ascontiguousarray(parent_offset, dtype=np.float32)
    if parent is not None and parent.shape != (n, n_out, n_t):
        raise ValueError(f"parent_offset must have shape {(n, n_out, n_t)}, got {parent.shape}")
    result = np.zeros(n, dtype=np.uint8)
    _function()(n, n_out, n_t, arrays[4].shape[0], *[a.ctypes.data for a in arrays], *[f.ctypes.data for f in flags],
                tolerance, reach, max_reach, None if parent is None else parent.ctypes.data, smooth_ratio,
                smooth_below, result.ctypes.data)
    return result.astype(bool)
