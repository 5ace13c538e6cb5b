# Scoring, results, reports and closed-loop rollouts: torch-free, so they also run
# in the sanitizer build.
pmp_add_test(evaluate_eval_test metrics_test.cpp report_test.cpp rollout_test.cpp
             LIBS pmp::evaluate pmp::plot pmp::sim ${OpenCV_LIBS})
target_include_directories(evaluate_eval_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

# `pmp demo`'s plan, its stage runner (child processes of /bin/sh or a stand-in pmp script)
# and the reading of its results: torch-free.
pmp_add_test(evaluate_demo_pipeline_test demo_pipeline_test.cpp stage_runner_test.cpp
             LIBS pmp::evaluate)

# The policy server's wire format: torch-free, runs under ASan too.
pmp_add_test(evaluate_serve_protocol_test serve_protocol_test.cpp LIBS pmp::serve)

if(PMP_WITH_TORCH)
  # Policy server: in-process inference, server + C++ and Python clients, the CLI.
  pmp_add_test(evaluate_serve_test inference_test.cpp server_test.cpp serve_cli_test.cpp
               LIBS pmp::inference pmp::preprocess OWN_PCH)
  target_precompile_headers(evaluate_serve_test REUSE_FROM train_policy_test)
  # server_test.cpp drives the raw socket helpers and the Python client from the source tree.
  target_include_directories(evaluate_serve_test PRIVATE ${PROJECT_SOURCE_DIR}/evaluate/src)
  target_compile_definitions(evaluate_serve_test PRIVATE PMP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  # `pmp demo --quick` end to end, through the pmp binary (PMP_BINARY).
  pmp_add_test(evaluate_demo_test demo_test.cpp LIBS nlohmann_json::nlohmann_json COST 100)
  # The privileged-state lane learns one task, through the pmp binary.
  pmp_add_test(evaluate_privileged_lane_test privileged_lane_test.cpp
               LIBS nlohmann_json::nlohmann_json COST 150)
endif()
