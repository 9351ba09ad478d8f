"""The one device resolver (nerflocbench.devices) and the --device choices."""

import pytest
import torch

from nerflocbench.devices import DEVICE_CHOICES, resolve_device
from nerflocbench.errors import NerfLocBenchError


def test_cpu_is_cpu():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("cpu", local_rank=3) == torch.device("cpu")


def test_auto_is_cuda_when_available_else_cpu():
    dev = resolve_device()                       # "auto" is the default
    if torch.cuda.is_available():
        assert dev == torch.device("cuda", 0)
    else:
        assert dev == torch.device("cpu")


@pytest.mark.parametrize("name", ["gpu", "", "cuda:x"])
def test_unknown_name_is_a_one_line_error(name):
    with pytest.raises(NerfLocBenchError, match="unknown device") as e:
        resolve_device(name)
    assert "\n" not in str(e.value) and "auto, cpu, cuda" in str(e.value)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
@pytest.mark.parametrize("name", ["cuda", "cuda:0"])
def test_missing_cuda_is_a_one_line_error(name):
    with pytest.raises(NerfLocBenchError, match="no CUDA device is available"):
        resolve_device(name)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_follows_the_local_rank():
    assert resolve_device("cuda") == torch.device("cuda", 0)
    assert resolve_device("auto", local_rank=0) == torch.device("cuda", 0)
    with pytest.raises(NerfLocBenchError, match="CUDA device"):
        resolve_device("cuda", local_rank=torch.cuda.device_count())


def test_cli_device_choices_are_these():
    from nerflocbench.cli import DEVICES
    assert DEVICES == DEVICE_CHOICES == ("auto", "cpu", "cuda")
