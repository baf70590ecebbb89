cmake_minimum_required(VERSION 3.18)
project(hybrid_shearwarp LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Threads REQUIRED)

add_library(hsw_core STATIC
  src/parallel.cpp src/volume.cpp src/classify.cpp src/rle.cpp src/shade.cpp src/factor.cpp src/zlist.cpp src/raster.cpp
  src/mesh.cpp src/texture.cpp src/clip.cpp src/composite.cpp src/warp.cpp src/render.cpp src/reference.cpp)
target_include_directories(hsw_core PUBLIC include)
target_link_libraries(hsw_core PUBLIC Threads::Threads)
target_compile_options(hsw_core PRIVATE -Wall -Wextra $<$<CONFIG:Release>:-O3>)
# Nothing of the core is exported from the module: hidden symbols are called directly (not through the PLT) and
# may be inlined within their file, which default visibility under -fPIC forbids.
set_target_properties(hsw_core PROPERTIES CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
# x86-64-v2 (SSE4.2) is what Blender 4.2+ itself requires on x86: rounding instructions for the inner loops.
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  target_compile_options(hsw_core PRIVATE -march=x86-64-v2)
endif()

# The Python module (built by scikit-build-core; skipped for a plain C++ build without Python).
if(SKBUILD OR HSW_BUILD_PYTHON)
  set(PYBIND11_FINDPYTHON ON)
  find_package(Python 3.11 REQUIRED COMPONENTS Interpreter Development.Module)
  find_package(pybind11 CONFIG REQUIRED)
  pybind11_add_module(_core python/bindings.cpp)
  target_link_libraries(_core PRIVATE hsw_core)
  install(TARGETS _core LIBRARY DESTINATION hybrid_shearwarp)
endif()
