"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

from clhf_exact.envs import safety_gym as sg


@pytest.fixture(scope="session")
def simulator_python():
    """The Safety-Gymnasium venv's interpreter; skips (naming the setup command) when there is none."""
    try:
        python = sg.find_python()
    except sg.SafetyGymUnavailable as error:
        pytest.skip(str(error))
    if python is None:
        pytest.skip(f"no Safety-Gymnasium venv; {sg.SETUP_HINT}")
    return python
