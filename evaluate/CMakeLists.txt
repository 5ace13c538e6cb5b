# Closed-loop evaluation, reports and the policy server, as three libraries so that each user
# builds only what it needs:
#   pmp_serve      observation types, wire protocol, socket, server core and client: what a
#                  robot links to talk to `pmp serve` (core, formats and JSON only);
#   pmp_evaluate   scoring, results, reports, closed-loop rollouts on the sim suite and the
#                  `pmp demo` pipeline (stages run as pmp child processes);
#   pmp_inference  in-process policies and offline evaluation (LibTorch, through train/).
pmp_add_library(serve
  SOURCES src/observation.cpp src/serve_protocol.cpp src/socket.cpp src/server.cpp src/client.cpp
  PUBLIC_DEPS pmp::formats pmp::core nlohmann_json::nlohmann_json
  PRIVATE_DEPS Threads::Threads)

pmp_add_library(evaluate
  SOURCES src/metrics.cpp src/offline_metrics.cpp src/results.cpp src/report.cpp src/rollout.cpp
          src/stage_runner.cpp src/demo_pipeline.cpp
  PUBLIC_DEPS pmp::serve pmp::sim pmp::plot
  PRIVATE_DEPS pmp::preprocess)

if(PMP_WITH_TORCH)
  pmp_add_library(inference
    SOURCES src/inference.cpp src/policy_eval.cpp
    PUBLIC_DEPS pmp::serve pmp::evaluate pmp::train
    PRIVATE_DEPS pmp::preprocess pmp::datasets)
  # Both sources include LibTorch (through pmp/train): they reuse pmp_train's precompiled
  # <torch/torch.h> (same flags: a static library, PIC).
  target_precompile_headers(pmp_inference REUSE_FROM pmp_train)
endif()
