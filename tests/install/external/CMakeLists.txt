# A project outside pmp's tree that uses an installed pmp, as a robot's code would.
cmake_minimum_required(VERSION 3.22)
project(pmp_external_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(pmp 0.1 REQUIRED COMPONENTS serve formats datasets)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE pmp::serve pmp::datasets)
