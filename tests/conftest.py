import warnings
from pathlib import Path

import pytest

# gymnasium-robotics warns about Adroit reward changes at import; it says nothing about our envs.
warnings.filterwarnings("ignore", message=".*Adroit.*")

TASKS = Path(__file__).resolve().parent.parent / "tasks"


@pytest.fixture
def tiny_task(tmp_path):
    """Write fetch-reach-far as a task file named 'tiny' with a small quick preset."""

    def write(epochs: int = 2, cycles: int = 2, learner: str = "", name: str = "tiny") -> Path:
        text = (TASKS / "fetch-reach-far.toml").read_text()
        text = text.replace('name = "fetch-reach-far"', f'name = "{name}"')
        quick = text.index("[presets.quick]")
        preset = (f"[presets.quick]\nepochs = {epochs}\ncycles = {cycles}\nrollouts = 2\n"
                  "batches = 5\ntest_rollouts = 2\n\n")
        text = text[:quick] + preset + text[text.index("[presets.paper]"):]
        if learner:
            text = text.replace("hidden = [64, 64]", f"hidden = [64, 64]\n{learner}")
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
        return path

    return write
