# The tests of the paper's measurements (density grid, PDF, spectrum, cluster size, box-counting dimension,
# power-law fits, the fields.h5 writer; their sources are in their folders' libraries). Included from the top-level
# CMakeLists.txt after tests/.

if(GRANULAR_BUILD_TESTS)
  # pure kernels: one rank is enough
  granular_gtest(test_analysis_kernels tests/test_analysis_kernels.cpp)
  granular_mpi_test(test_analysis_kernels 1 1)
  # distributed: every result must be the same on 1, 2 and 3 ranks (3 does not divide the grids used)
  granular_gtest(test_spectrum tests/test_spectrum.cpp)
  granular_gtest(test_analysis tests/test_analysis.cpp)
  foreach(np 1 2 3)
    granular_mpi_test(test_spectrum ${np} 1)
    granular_mpi_test(test_analysis ${np} 1)
  endforeach()
  # the analysis is not threaded; one 2-thread run guards against that changing silently
  granular_mpi_test(test_analysis 2 2)
endif()

# fields.h5 as a user sees it: h5py reads the file test_analysis wrote on 2 ranks, with no knowledge of the code.
# Checks: three frames with t and step; density is g^3 float32 with mean 1; the pdf integrates to 1 and its
# variance is <(rho - 1)^2> of the grid within a bin; the spectrum sums to that variance (float32 grid: 1e-5).
if(GRANULAR_BUILD_TESTS AND GRANULAR_PYTHON)
  set_tests_properties(test_analysis.np2.t1 PROPERTIES FIXTURES_SETUP analysis_fields_np2)
  add_test(NAME test_analysis_fields_h5py COMMAND ${GRANULAR_PYTHON} -c [=[
import h5py, numpy as np
f = h5py.File("test_analysis_fields_np2_t1.h5", "r")
fr = f["frames"]
assert sorted(fr) == ["000000", "000001", "000002"], list(fr)
assert [float(fr[k].attrs["t"]) for k in sorted(fr)] == [0.5, 1.5, 2.5]
assert int(fr["000002"].attrs["step"]) == 30
for k in sorted(fr):
    g = fr[k]
    rho = g["density"][...].astype(np.float64)
    assert g["density"].dtype == np.float32 and rho.shape == (10, 10, 10), (g["density"].dtype, rho.shape)
    e, p = g["pdf_edges"][...], g["pdf"][...]
    w = np.diff(e)
    c = 0.5 * (e[1:] + e[:-1])
    var = ((rho - 1) ** 2).mean()
    assert abs((p * w).sum() - 1) < 1e-12
    assert abs(((c - 1) ** 2 * p * w).sum() - var) <= w[0] * (np.sqrt(var) + w[0] / 4)
    assert abs(rho.mean() - 1) < 1e-6
    s = g["spectrum"][...]
    assert np.array_equal(g["spectrum_k"][...], np.arange(len(s)))
    assert abs(s.sum() - var) < 1e-5 * var, (s.sum(), var)
print("fields.h5 ok")
]=])
  set_tests_properties(test_analysis_fields_h5py PROPERTIES FIXTURES_REQUIRED analysis_fields_np2)
endif()
