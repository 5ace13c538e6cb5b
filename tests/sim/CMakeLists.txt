# The MuJoCo task suite: renderer and meshes, environments and experts, dumps through ingest.
pmp_add_test(sim_render_test render_test.cpp LIBS pmp::sim)
pmp_add_test(sim_env_test env_test.cpp LIBS pmp::sim)
pmp_add_test(sim_dump_test dump_test.cpp LIBS pmp::sim pmp::formats)
add_dependencies(sim_dump_test pmp)
pmp_add_test(task_golden_test task_golden_test.cpp LIBS pmp::sim)
# Reads the internal task table (sim/src/tasks/task.hpp).
pmp_add_test(sim_task_registry_test task_registry_test.cpp LIBS pmp::sim)
target_include_directories(sim_task_registry_test PRIVATE ${PROJECT_SOURCE_DIR}/sim/src)
