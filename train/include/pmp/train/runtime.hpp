// Process-wide run-time set-up for code that runs policies: thread pools and the allocator.
// Building a Policy changes neither (a host program keeps its own settings); the trainer, the
// CLI's commands and the policy server call these explicitly. Torch-free header.
#pragma once

namespace pmp::train {

/// Sets the CPU threads the model code uses, n >= 1: LibTorch's intra-op pool and OpenBLAS's
/// own pool. Debian's LibTorch sends its matrix products (convolutions on the im2col path,
/// linears) to OpenBLAS's pthread build, whose pool at::set_num_threads does not reach; left at
/// one spinning thread per core beside LibTorch's, it cost a batch-1 tiny-pmp prediction 3.4x
/// the CPU time and 5x the wall time on a loaded 2-core machine. Call this instead of
/// at::set_num_threads.
void set_num_threads(int n);
/// OpenBLAS's thread count, and setting it alone (for benchmarks that reproduce the default).
int blas_num_threads();
void set_blas_num_threads(int n);

/// Keeps freed memory in the process instead of handing it back to the kernel after every
/// training step (glibc malloc: mmap threshold 32 MiB, trim threshold 1 GiB, top pad 64 MiB).
/// With glibc's defaults each step's activations and gradients (tens to hundreds of MB) were
/// unmapped or trimmed when freed and faulted in again on the next step: 14 % of a tiny-pmp
/// training step was page faults, and the step took 1.6x as long (330 vs 200 ms, batch 32,
/// one thread). Process-wide and idempotent.
void tune_allocator_for_training();

}  // namespace pmp::train
