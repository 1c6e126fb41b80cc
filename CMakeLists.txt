cmake_minimum_required(VERSION 3.18)
project(ude2 VERSION 0.1.0 LANGUAGES CXX)

# ude2: one static library, thin programs, one test binary with a CTest entry per test file (+ slow, layers).

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

option(UDE2_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(UDE2_BUILD_TESTS "Build the Catch2 tests" ON)
option(UDE2_BUILD_BENCH "Build the benchmarks" ON)
# libFuzzer programs, one per parser (fuzz/targets.h), with ASan + UBSan; clang only. This build has nothing
# else in it (scripts/fuzz.sh configures build-fuzz/ with it).
option(UDE2_FUZZ "Build only the libFuzzer targets (clang: -fsanitize=fuzzer,address,undefined)" OFF)
# With a CUDA LibTorch built with NCCL (-DTorch_DIR=...), data parallel runs on CUDA devices use c10d's NCCL
# process group; Gloo otherwise. Never built on the CPU machines this project is developed on.
option(UDE2_NCCL "Use c10d's NCCL process group for run.device cuda (a CUDA LibTorch with NCCL)" OFF)

find_package(Torch REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(spdlog REQUIRED)
find_package(CLI11 REQUIRED)
# The official UDE-2 configs are YAML (ude2-data import-official).
find_package(yaml-cpp REQUIRED)
find_package(TinyGLTF REQUIRED)  # Debian builds it as a shared library (README.Debian)
find_package(Threads REQUIRED)
# ude2-serve: HTTP/1.1 and WebSocket on Boost.Beast (header-only, with Asio).
find_package(Boost 1.74 REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(SNDFILE REQUIRED IMPORTED_TARGET sndfile)
pkg_check_modules(SAMPLERATE REQUIRED IMPORTED_TARGET samplerate)
pkg_check_modules(LIBZIP REQUIRED IMPORTED_TARGET libzip)
pkg_check_modules(AUBIO REQUIRED IMPORTED_TARGET aubio)
pkg_check_modules(CAIRO REQUIRED IMPORTED_TARGET cairo)
pkg_check_modules(FLUIDSYNTH REQUIRED IMPORTED_TARGET fluidsynth)
# Videos: H.264 (libx264 inside Debian's libavcodec) and AAC in mp4, through FFmpeg's libraries.
pkg_check_modules(FFMPEG REQUIRED IMPORTED_TARGET libavformat libavcodec libswscale libavutil)
# flite ships no pkg-config file: the library, the US English front end and the four CMU voices.
set(UDE2_FLITE_LIBS "")
foreach(lib flite_cmu_us_kal flite_cmu_us_awb flite_cmu_us_rms flite_cmu_us_slt flite_usenglish flite_cmulex flite)
  find_library(UDE2_LIB_${lib} NAMES ${lib} REQUIRED)
  list(APPEND UDE2_FLITE_LIBS ${UDE2_LIB_${lib}})
endforeach()

if(UDE2_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

add_compile_options(-Wall -Wextra -Wno-unused-parameter -Wno-array-bounds)

if(UDE2_FUZZ)
  # The parsers and what they stand on (core, io, motion, CLIP's tokenizer), instrumented for coverage; then one
  # program per target, each its own libFuzzer main.
  file(GLOB UDE2_FUZZ_LIB_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/src/core/*.cpp ${CMAKE_SOURCE_DIR}/src/io/*.cpp
       ${CMAKE_SOURCE_DIR}/src/motion/*.cpp)
  list(APPEND UDE2_FUZZ_LIB_SOURCES ${CMAKE_SOURCE_DIR}/src/encoders/clip_bpe.cpp ${CMAKE_SOURCE_DIR}/src/serve/request.cpp
       ${CMAKE_SOURCE_DIR}/fuzz/targets.cpp)
  set(UDE2_FUZZ_FLAGS -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer -g)
  add_library(ude2-fuzz STATIC ${UDE2_FUZZ_LIB_SOURCES})
  target_include_directories(ude2-fuzz PUBLIC ${CMAKE_SOURCE_DIR}/src ${CMAKE_SOURCE_DIR}/fuzz)
  target_compile_definitions(ude2-fuzz PUBLIC JSON_DIAGNOSTICS=1 UDE2_VERSION="${PROJECT_VERSION}")
  target_compile_options(ude2-fuzz PUBLIC ${UDE2_FUZZ_FLAGS} -fsanitize=fuzzer-no-link)
  target_link_libraries(ude2-fuzz PUBLIC torch nlohmann_json::nlohmann_json spdlog::spdlog Threads::Threads
    PkgConfig::SNDFILE PkgConfig::SAMPLERATE PkgConfig::LIBZIP PkgConfig::AUBIO yaml-cpp TinyGLTF::TinyGLTF)
  target_link_options(ude2-fuzz PUBLIC -fsanitize=address,undefined)
  target_precompile_headers(ude2-fuzz PUBLIC <torch/torch.h> <nlohmann/json.hpp> <spdlog/spdlog.h>)
  foreach(t bvh npy npz pickle audio textgrid config checkpoint_state clip_vocab clip_text yaml torch_file gltf
          serve_request)
    add_executable(fuzz-${t} ${CMAKE_SOURCE_DIR}/fuzz/fuzz_main.cpp)
    target_compile_definitions(fuzz-${t} PRIVATE UDE2_FUZZ_TARGET="${t}")
    target_link_libraries(fuzz-${t} PRIVATE ude2-fuzz)
    target_link_options(fuzz-${t} PRIVATE -fsanitize=fuzzer)
    target_precompile_headers(fuzz-${t} REUSE_FROM ude2-fuzz)
  endforeach()
  return()
endif()

file(GLOB_RECURSE UDE2_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/src/*.cpp)
list(FILTER UDE2_SOURCES EXCLUDE REGEX ".*/src/cli/.*_main\\.cpp$")

# One static library; the programs are thin mains over it. The model kinds are one table (src/cli/kinds.cpp),
# so nothing depends on static initialisation and the linker may drop what a program does not use.
add_library(ude2 STATIC ${UDE2_SOURCES})
target_include_directories(ude2 PUBLIC ${CMAKE_SOURCE_DIR}/src)
target_compile_definitions(ude2 PUBLIC JSON_DIAGNOSTICS=1 UDE2_VERSION="${PROJECT_VERSION}")
if(UDE2_NCCL)
  target_compile_definitions(ude2 PRIVATE USE_C10D_NCCL=1)
endif()
target_link_libraries(ude2 PUBLIC torch nlohmann_json::nlohmann_json spdlog::spdlog CLI11::CLI11 Threads::Threads
  PkgConfig::SNDFILE PkgConfig::SAMPLERATE PkgConfig::LIBZIP PkgConfig::AUBIO PkgConfig::CAIRO
  PkgConfig::FLUIDSYNTH PkgConfig::FFMPEG yaml-cpp TinyGLTF::TinyGLTF Boost::headers ${UDE2_FLITE_LIBS})
# LibTorch headers cost ~20 s per translation unit: compile them once.
target_precompile_headers(ude2 PUBLIC <torch/torch.h> <nlohmann/json.hpp> <spdlog/spdlog.h>)

foreach(prog train eval generate data serve)
  add_executable(ude2-${prog} src/cli/${prog}_main.cpp)
  target_link_libraries(ude2-${prog} PRIVATE ude2)
  target_precompile_headers(ude2-${prog} REUSE_FROM ude2)
endforeach()
# ude2-serve finds its page (web/) and three.js (tests/web/node_modules/three, npm) in the source tree when it is not
# installed; installed, both lie in share/ude2/web.
target_compile_definitions(ude2-serve PRIVATE UDE2_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
install(TARGETS ude2-train ude2-eval ude2-generate ude2-data ude2-serve RUNTIME DESTINATION bin)
install(DIRECTORY ${CMAKE_SOURCE_DIR}/web/ DESTINATION share/ude2/web)
install(DIRECTORY ${CMAKE_SOURCE_DIR}/tests/web/node_modules/three/build ${CMAKE_SOURCE_DIR}/tests/web/node_modules/three/examples
        DESTINATION share/ude2/web/vendor/three OPTIONAL FILES_MATCHING PATTERN "*.js")

if(UDE2_BUILD_TESTS)
  enable_testing()
  find_package(Catch2 2 REQUIRED)
  file(GLOB UDE2_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/tests/*.cpp)
  # The fuzz targets run in the tests too: tests/fuzz/<target>/ holds the findings, replayed by test_fuzz_regressions.
  add_executable(ude2-tests ${UDE2_TEST_SOURCES} ${CMAKE_SOURCE_DIR}/fuzz/targets.cpp)
  target_include_directories(ude2-tests PRIVATE ${CMAKE_SOURCE_DIR}/fuzz)
  target_link_libraries(ude2-tests PRIVATE ude2 Catch2::Catch2)
  target_precompile_headers(ude2-tests REUSE_FROM ude2)
  target_compile_definitions(ude2-tests PRIVATE
    UDE2_SOURCE_DIR="${CMAKE_SOURCE_DIR}" UDE2_BIN_DIR="${CMAKE_RUNTIME_OUTPUT_DIRECTORY}")
  # assimp, where installed, is the BVH client the tests compare ude2's files with (test_io_bvh.cpp); without it
  # those tests skip with a warning.
  find_package(assimp QUIET)
  if(assimp_FOUND)
    target_link_libraries(ude2-tests PRIVATE assimp::assimp)
    target_compile_definitions(ude2-tests PRIVATE UDE2_HAVE_ASSIMP=1)
  endif()
  # One CTest entry per test file, named after it: tests/test_io_bvh.cpp -> "io_bvh", which runs that file's
  # tests (Catch's file-name tag "#test_io_bvh") except the [slow] ones; a file with only [slow] tests has no
  # fast entry. Every [slow] test runs in the one "slow" entry. Each entry fails if it matches no test.
  set(UDE2_HAS_SLOW OFF)
  foreach(src ${UDE2_TEST_SOURCES})
    get_filename_component(stem ${src} NAME_WE)
    if(NOT stem MATCHES "^test_" OR stem STREQUAL "test_main")
      continue()
    endif()
    string(REGEX REPLACE "^test_" "" entry ${stem})
    file(STRINGS ${src} case_lines REGEX "TEST_CASE\\(")
    set(has_fast OFF)
    foreach(line ${case_lines})
      if(line MATCHES "\\[slow\\]")
        set(UDE2_HAS_SLOW ON)
      else()
        set(has_fast ON)
      endif()
    endforeach()
    if(has_fast)
      add_test(NAME ${entry} COMMAND ude2-tests "[#${stem}]~[slow]" "-#" --warn NoTests --order decl)
      set_tests_properties(${entry} PROPERTIES LABELS "fast" WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
    endif()
  endforeach()
  if(UDE2_HAS_SLOW)
    add_test(NAME slow COMMAND ude2-tests "[slow]" --warn NoTests)
    set_tests_properties(slow PROPERTIES LABELS "slow" WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
  endif()
  # The house's layering (scripts/layers.py): each folder of src/ includes only the folders its row of the
  # allowed-edges table names, and docs/architecture.md's diagram is drawn from that table. The generation
  # engine's functions stay under 60 lines (scripts/function_lengths.py).
  # Python is required with the tests: the layer check, the encoder export and the fixtures run under it, and an
  # entry that vanished when it is missing would pass by not existing.
  find_package(Python3 COMPONENTS Interpreter REQUIRED)
  add_test(NAME layers COMMAND ${Python3_EXECUTABLE} ${CMAKE_SOURCE_DIR}/scripts/layers.py --check)
  set_tests_properties(layers PROPERTIES LABELS "fast" WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
  add_test(NAME function_lengths COMMAND ${Python3_EXECUTABLE} ${CMAKE_SOURCE_DIR}/scripts/function_lengths.py
           --max 60 src/generator)
  set_tests_properties(function_lengths PROPERTIES LABELS "fast" WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
  # The tree is formatted by the root .clang-format (clang-format 14, installed by scripts/setup.sh).
  add_test(NAME format COMMAND bash ${CMAKE_SOURCE_DIR}/scripts/format.sh --check)
  set_tests_properties(format PROPERTIES LABELS "fast" WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
endif()

if(UDE2_BUILD_BENCH)
  # assimp is the comparison point of the BVH loading benchmark.
  find_package(assimp QUIET)
  file(GLOB UDE2_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/bench/bench_*.cpp)
  foreach(src ${UDE2_BENCH_SOURCES})
    get_filename_component(name ${src} NAME_WE)
    string(REPLACE "bench_" "ude2-bench-" exe ${name})
    add_executable(${exe} ${src})
    target_link_libraries(${exe} PRIVATE ude2)
    target_precompile_headers(${exe} REUSE_FROM ude2)
    if(assimp_FOUND)
      target_link_libraries(${exe} PRIVATE assimp::assimp)
      target_compile_definitions(${exe} PRIVATE UDE2_HAVE_ASSIMP=1)
    endif()
  endforeach()
endif()
