# The particle filter's C libraries: the CUDA one where nvcc is installed, and its host build
# (the same shared code on the CPU, for the parity tests) everywhere.
NVCC     ?= nvcc
CXX      ?= g++
BUILD    := build
# binaries for Ampere (sm_80), Jetson Orin (sm_87) and Hopper (sm_90), and Turing-level PTX
# that any other GPU from sm_75 up compiles when the library loads
CUDA_ARCH ?= -gencode arch=compute_80,code=sm_80 -gencode arch=compute_87,code=sm_87 \
             -gencode arch=compute_90,code=sm_90 -gencode arch=compute_75,code=compute_75
# more nvcc flags (the device kit adds -Xptxas -v for the registers and spills report)
NVCC_EXTRA ?=
HEADERS  := crane.cuh philox.cuh pf_filter.cuh pf_common.h boomstate_pf.h
# no contraction into FMA on the host: the numba kernels do not contract either
HOST_FLAGS := -std=c++20 -O2 -fPIC -shared -pthread -Wall -Wextra -ffp-contract=off -fno-fast-math

.PHONY: all host device clean

all: host device

host: $(BUILD)/libboomstate_pf_host.so

device: $(BUILD)/libboomstate_pf.so

$(BUILD)/libboomstate_pf_host.so: pf_host.cpp pf_graph.cuh $(HEADERS)
	mkdir -p $(BUILD)
	$(CXX) $(HOST_FLAGS) -o $@ pf_host.cpp

$(BUILD)/libboomstate_pf.so: pf_cuda.cu team.cuh pf_graph.cuh $(HEADERS)
	mkdir -p $(BUILD)
	$(NVCC) -std=c++17 -O3 -shared -Xcompiler -fPIC -cudart static $(CUDA_ARCH) $(NVCC_EXTRA) \
	    -o $@ pf_cuda.cu

clean:
	rm -rf $(BUILD)
