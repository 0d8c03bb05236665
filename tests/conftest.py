import pytest
import torch

from robot.workspace import Workspace


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    torch.set_num_threads(1)


@pytest.fixture
def workspace() -> Workspace:
    return Workspace()


@pytest.fixture
def sim_cell(workspace):
    from sim_backend.cell import SimCell, SimConfig

    cell = SimCell(workspace, SimConfig(seed=3))
    yield cell
    cell.close()
