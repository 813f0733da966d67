"""The CUDA block's team (observers/cuda/team.cuh: the particle filter's fused reductions and
scans, two barriers a reduction) run on host threads by an emulation of a block's barriers and
warp shuffles (block_team_emulated.cpp), where no GPU is: every member's results against the
exact ones, for blocks of one warp to 1,024 threads, the calls back to back as pf_step makes
them. Removing the barrier between the warps' rows and warp 0's reading of them makes it fail
(tried: 192 to 256 of 11,520 results wrong at 64 threads). A race between two calls would need a
member preempted within a few reads, which the emulation seldom makes happen: that is
compute-sanitizer's racecheck on a GPU (the device kit's stage 2)."""

import shutil
import subprocess
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
CUDA_DIR = HERE.parents[1] / "observers" / "cuda"


@pytest.fixture(scope="module")
def emulated(tmp_path_factory):
    """The emulation built with g++ (as the host build of the library is)."""
    cxx = shutil.which("g++")
    assert cxx, "g++ builds the CUDA library's host build and this emulation: install it"
    exe = tmp_path_factory.mktemp("team") / "block_team_emulated"
    subprocess.run([cxx, "-std=c++20", "-O1", "-pthread", "-Wall", "-Wextra", "-Werror",
                    "-I", str(CUDA_DIR), "-o", str(exe), str(HERE / "block_team_emulated.cpp")],
                   check=True, capture_output=True, text=True)
    return exe


@pytest.mark.parametrize("threads, rounds", [(32, 6), (96, 6), (256, 4), (1024, 2)])
def test_the_blocks_reductions_and_scans_give_every_member_the_exact_results(emulated, threads,
                                                                            rounds):
    r = subprocess.run([str(emulated), str(threads), str(rounds)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    # per round and member: 16 + 8 + 3 + 15 + 2 + 1 results checked
    assert r.stdout.split() == ["ok", str(45 * threads * rounds)]


def test_a_block_size_the_team_cannot_take_is_refused(emulated):
    r = subprocess.run([str(emulated), "100", "1"], capture_output=True, text=True)
    assert r.returncode == 2 and "multiple of 32" in r.stderr
