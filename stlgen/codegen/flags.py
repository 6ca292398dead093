"""The compiler flags of the two profiles (strict: IEEE, bit-reproducible; fast: -ffast-math with vector libm) and the
warning flags every generated file is built with."""
from __future__ import annotations

#: strict IEEE profile (the default): bit for bit the same results in a single run, in every lane of a batch and on
#: every machine. stlgen's own elementary functions (STLGEN_OWN_LIBM: stlgen_libm.h, stlgen.codegen.libm) replace
#: the C library's, which picks its code by CPU; no fused multiply-add anywhere (-ffp-contract=off: gcc contracts
#: a * b + c on aarch64 and with -march=native otherwise); -fno-trapping-math lets gcc if-convert the functions'
#: selects (it changes no value, only which floating-point exception flags may be raised), so the lane loops
#: (`#pragma omp simd`, -fopenmp-simd) run in the widest vectors of the machine (-march=native) with the same bits;
#: -O3 vectorises the driver's loops over the runs of a batch too (15 % per run-step at B = 128), no value changes;
#: -fschedule-insns -fsched-pressure: gcc's scheduling before register allocation, which reorders instructions
#: along their dependencies and changes no value (one run's loop 3-8 %, a batch of 128 11-16 % faster on AVX-512
#: and AVX2 code, benchmarks/strict_flags.py; docs/performance.md, fourth pass)
STRICT_FLAGS = ("-std=c99", "-O3", "-g0", "-march=native", "-fno-fast-math", "-fno-math-errno", "-fno-trapping-math",
                "-ffp-contract=off", "-fschedule-insns", "-fsched-pressure", "-fopenmp-simd", "-DSTLGEN_OWN_LIBM")


#: opt-in fast profile (results differ at the 1e-14 level)
#: (-fno-builtin-cos: gcc's sin + cos -> sincos fusion would block vectorisation; -fopenmp-simd and STLGEN_SIMD:
#: the lane kernels' `#pragma omp simd` loops, calling glibc's vector libm)
FAST_FLAGS = ("-std=c99", "-O3", "-g0", "-march=native", "-ffast-math", "-fno-builtin-cos", "-fopenmp-simd",
              "-DSTLGEN_SIMD")


#: what the golden files and the test suite compile with
WARNING_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
