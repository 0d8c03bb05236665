"""--device: resolving it, the agent on a named device, checkpoints across devices, and the
network sizes. The CUDA case runs where a GPU is (skipped here, never faked): the CPU tests
drive the same code path with torch.device("cpu") given explicitly."""

import io
from dataclasses import replace

import numpy as np
import pytest
import torch

from learning.agent import AgentConfig, ASRAgent
from learning.device import DeviceError, describe, resolve_device
from learning.networks import NET_SIZES, NetConfig, QNetwork, sized
from learning.replay import ReplayMemory, Transition

CUDA = torch.cuda.is_available()


def scene(rng):
    hm = np.zeros((128, 128), np.float32)
    r, c = rng.integers(10, 90, size=2)
    hm[r : r + 30, c : c + 12] = 0.035
    return hm


def memory(rng, n=24):
    m = ReplayMemory()
    for i in range(n):
        hm = scene(rng)
        m.add(
            Transition(
                hm, i % 2, (int(rng.integers(128)), 40), i % 16, float(i % 3 == 0), hm, 0, True
            )
        )
    return m


@pytest.mark.skipif(CUDA, reason="a machine with CUDA resolves auto to it")
def test_auto_is_the_cpu_without_cuda_and_cuda_is_one_clear_line():
    assert resolve_device("auto") == torch.device("cpu")
    assert resolve_device(" CPU ") == torch.device("cpu")
    for name in ("cuda", "cuda:0", "cuda:3"):
        with pytest.raises(DeviceError, match=rf"--device {name}: no CUDA here") as caught:
            resolve_device(name)
        assert "\n" not in str(caught.value) and "use cpu" in str(caught.value)


@pytest.mark.parametrize("name", ["gpu", "cuda:", "cuda:-1", "cuda0", ""])
def test_an_unknown_device_names_the_choices(name):
    with pytest.raises(DeviceError, match="choose one of: auto .* cpu | cuda | cuda:N"):
        resolve_device(name)


def test_a_cuda_index_beyond_the_machine_s_devices(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    assert resolve_device("auto") == torch.device("cuda")
    with pytest.raises(DeviceError, match="this machine has 2 CUDA device"):
        resolve_device("cuda:2")


def test_the_seed_draws_the_same_network_on_every_device():
    """The weights are drawn on the CPU, then moved: a device does not change the init."""
    a = ASRAgent(AgentConfig(), seed=4)
    b = ASRAgent(AgentConfig(), seed=4, device=resolve_device("cpu"))
    for (name, x), (_, y) in zip(a.net.state_dict().items(), b.net.state_dict().items()):
        assert torch.equal(x, y), name


def all_tensors(state):
    if isinstance(state, torch.Tensor):
        yield state
    elif isinstance(state, dict | list | tuple):
        for value in state.values() if isinstance(state, dict) else state:
            yield from all_tensors(value)


def agent_on(device, config=AgentConfig(gamma=0.9, target_update_steps=2)):
    return ASRAgent(config, seed=1, device=device)


def test_checkpoints_hold_cpu_tensors_and_resume_the_same_learning():
    rng = np.random.default_rng(0)
    m = memory(rng)
    trained = agent_on(resolve_device("cpu"))
    for _ in range(3):
        trained.update(m.sample(8, np.random.default_rng(_)))
    buf = io.BytesIO()
    torch.save(trained.state_dict(), buf)
    state = torch.load(io.BytesIO(buf.getvalue()), weights_only=True)  # no map_location
    tensors = list(all_tensors(state))
    assert tensors and all(t.device.type == "cpu" for t in tensors)
    restored = agent_on(torch.device("cpu"))
    restored.load_state_dict(state)
    hm = scene(np.random.default_rng(9))
    assert np.array_equal(restored.q1_map(hm, 0), trained.q1_map(hm, 0))
    batch = m.sample(8, np.random.default_rng(7))
    assert restored.update(batch) == trained.update(batch)  # Adam's moments came along
    assert np.array_equal(restored.q1_map(hm, 0), trained.q1_map(hm, 0))


def test_a_checkpoint_written_on_a_gpu_loads_on_the_cpu(tmp_path):
    """The file a CUDA run of an older layout could hold: storages tagged cuda:0. The run
    directory's reader maps them to the CPU (app.storage.runs.read_checkpoint)."""
    from app.storage.runs import read_checkpoint

    def tagged(storage):  # every CPU storage saved as if it lived on the first GPU
        return "cuda:0" if getattr(storage, "device", None) == torch.device("cpu") else None

    registry = torch.serialization._package_registry
    before = list(registry)
    torch.serialization.register_package(1, tagged, lambda obj, location: None)
    try:
        agent = agent_on("cpu")
        path = tmp_path / "main_0000001.pt"
        torch.save({"step": 1, "stage": "main", "agent": agent.state_dict()}, path)
    finally:
        registry[:] = before
    assert b"cuda:0" in path.read_bytes()
    restored = agent_on("cpu")
    restored.load_state_dict(read_checkpoint(path)["agent"])
    hm = scene(np.random.default_rng(2))
    assert np.array_equal(restored.q1_map(hm, 0), agent.q1_map(hm, 0))


def test_network_sizes():
    small, paper = (sized(NetConfig(), s) for s in ("small", "paper"))
    assert small == NetConfig() and set(NET_SIZES) == {"small", "paper"}
    assert paper.widths == (16, 32, 64, 128, 128) and paper.crop_widths == (16, 32, 64, 128)
    count = {
        s: sum(p.numel() for p in QNetwork(c).parameters()) for s, c in (("s", small), ("p", paper))
    }
    assert count["s"] == 162_234 and count["p"] > 15 * count["s"]
    with pytest.raises(ValueError, match="unknown network size 'huge'"):
        sized(NetConfig(), "huge")


def test_the_paper_sized_network_is_exactly_equivariant():
    net = QNetwork(sized(NetConfig(), "paper")).eval()
    hm = torch.from_numpy(scene(np.random.default_rng(3)))[None]
    flags = torch.zeros(1)
    with torch.no_grad():
        q = net.q1_map(hm, flags)
        q_turned = net.q1_map(torch.rot90(hm, 1, (-2, -1)), flags)
    assert torch.allclose(torch.rot90(q, 1, (-2, -1)), q_turned, atol=1e-5)


@pytest.mark.skipif(not CUDA, reason="needs a CUDA device")
def test_cuda_learns_what_the_cpu_learns_and_checkpoints_cross_over():
    rng = np.random.default_rng(0)
    m = memory(rng)
    config = replace(AgentConfig(gamma=0.9, target_update_steps=2), batch_size=8)
    cpu, gpu = agent_on("cpu", config), agent_on(resolve_device("cuda"), config)
    for k in range(4):
        batch = m.sample(8, np.random.default_rng(k))
        a, b = cpu.update(batch), gpu.update(batch)
        assert a["loss_q1"] == pytest.approx(b["loss_q1"], rel=1e-3, abs=1e-5)
    hm = scene(np.random.default_rng(5))
    np.testing.assert_allclose(gpu.q1_map(hm, 0), cpu.q1_map(hm, 0), atol=1e-4)
    assert gpu.act(hm, 0, 0.0).pixel == cpu.act(hm, 0, 0.0).pixel
    back = agent_on("cpu", config)
    back.load_state_dict(gpu.state_dict())
    np.testing.assert_allclose(back.q1_map(hm, 0), gpu.q1_map(hm, 0), atol=1e-4)
    assert "cuda" in describe(gpu.device)
