# Closed-loop evaluation, reports, policy server — issues 9 and 10.
# Scoring, results and reports (issue 9) need no LibTorch: without PMP_WITH_TORCH (the
# sanitizer build) pmp::evaluate holds only these, so their tests run under ASan too.
set(PMP_EVALUATE_CORE_SOURCES src/metrics.cpp src/results.cpp src/report.cpp src/rollout.cpp)
# Policy server (issue 10): observation types, wire protocol, server and client are torch-free
# (so rollouts and the protocol test build without LibTorch); in-process inference is not.
set(PMP_EVALUATE_SERVE_SOURCES
    src/observation.cpp src/serve_protocol.cpp src/socket.cpp src/server.cpp src/client.cpp)
set(PMP_EVALUATE_INFERENCE_SOURCES src/inference.cpp)
if(PMP_WITH_TORCH)
  pmp_add_library(evaluate
    SOURCES ${PMP_EVALUATE_CORE_SOURCES} ${PMP_EVALUATE_SERVE_SOURCES}
            ${PMP_EVALUATE_INFERENCE_SOURCES}
            src/policy_eval.cpp  # `pmp eval`: policy replicas, offline metrics
    PUBLIC_DEPS pmp::train pmp::sim pmp::plot
    PRIVATE_DEPS pmp::preprocess)
  # inference.cpp and policy_eval.cpp include LibTorch (through pmp/train): they reuse
  # pmp_train's precompiled <torch/torch.h> (same flags: a static library, PIC), ~30 s less each.
  # The torch-free sources skip it rather than load a header they do not use.
  target_precompile_headers(pmp_evaluate REUSE_FROM pmp_train)
  set_source_files_properties(${PMP_EVALUATE_CORE_SOURCES} ${PMP_EVALUATE_SERVE_SOURCES}
                              PROPERTIES SKIP_PRECOMPILE_HEADERS ON)
else()
  pmp_add_library(evaluate
    SOURCES ${PMP_EVALUATE_CORE_SOURCES} ${PMP_EVALUATE_SERVE_SOURCES}
    PUBLIC_DEPS pmp::sim pmp::plot nlohmann_json::nlohmann_json
    PRIVATE_DEPS pmp::preprocess)
endif()
