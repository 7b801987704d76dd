"""What crosses into a compiled kernel: float64, C-contiguous, writeable; copied only when it is not."""

import numpy as np

from controller.kernel_arrays import kernel_array


def test_a_fresh_float_array_passes_as_itself():
    a = np.zeros((4, 3))
    assert kernel_array(a) is a


def test_views_and_other_dtypes_become_fresh_float_arrays_with_the_same_values():
    base = np.arange(12.0).reshape(3, 4)
    ro = base.copy()
    ro.flags.writeable = False
    for view in (base[:, ::2], base.T, ro, np.arange(12).reshape(3, 4), np.broadcast_to(base[0], (5, 4))):
        out = kernel_array(view)
        assert out.dtype == np.float64 and out.flags.c_contiguous and out.flags.writeable
        np.testing.assert_array_equal(out, view)
    assert not np.shares_memory(kernel_array(ro), ro)


def test_a_shape_broadcasts_first():
    out = kernel_array([1.0, 2.0, 3.0], (2, 3))
    assert out.shape == (2, 3) and out.flags.writeable
    np.testing.assert_array_equal(out, [[1.0, 2.0, 3.0]] * 2)
