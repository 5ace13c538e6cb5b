# Streaming training reader — issue 5. No sources yet: an interface target over its deps.
pmp_add_library(datasets PUBLIC_DEPS pmp::formats pmp::preprocess)
