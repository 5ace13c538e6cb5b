# Streaming training reader: windows, pads, order, shards, prefetching workers,
# on-the-fly point maps, augmentation, normalisation. No LibTorch: batches are plain buffers.
find_package(Threads REQUIRED)
pmp_add_library(datasets
  SOURCES
    src/config.cpp
    src/sampler.cpp
    src/block_cache.cpp
    src/augment.cpp
    src/normalize.cpp
    src/loader.cpp
  PUBLIC_DEPS pmp::formats pmp::preprocess Threads::Threads)
