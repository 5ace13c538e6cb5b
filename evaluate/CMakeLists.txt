# Closed-loop evaluation, reports, policy server — issues 9 and 10. No sources yet.
pmp_add_library(evaluate PUBLIC_DEPS pmp::train pmp::sim)
