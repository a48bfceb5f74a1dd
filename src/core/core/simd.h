// Kernels built for several instruction sets, picked at load time (GCC's target_clones, an ifunc
// per function). Off under ThreadSanitizer, whose runtime is not yet set up when the dynamic
// loader runs the ifunc resolvers (the process crashed before main).
#pragma once

#if defined(__SANITIZE_THREAD__)
#define SHIFTSTACK_CLONES
#else
#define SHIFTSTACK_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#endif
