"""Fixtures shared by the test modules, and the ``unit`` / ``integration`` split.

A test is ``integration`` if it is marked so (a module's ``pytestmark``, or one test's decorator): it runs notebooks,
Storm, Dask, the simulator or a CLI in a subprocess. Every other test is marked ``unit`` here, so ``-m unit`` runs
the fast in-process tier alone.
"""

from __future__ import annotations

import pytest

from clhf_exact.envs import safety_gym as sg


def pytest_collection_modifyitems(items):
    for item in items:
        if item.get_closest_marker("integration") is None:
            item.add_marker(pytest.mark.unit)


@pytest.fixture(scope="session")
def binding_lake_optimum():
    """The binding FrozenLake variant and its exact C-CMDP optimum (the DUAL path), solved once per test process:
    several modules read it, and the result is frozen (every array read-only), so sharing it is safe."""
    from clhf_exact import solve_chance_constrained
    from clhf_exact.envs import frozen_lake_variant

    instance = frozen_lake_variant("binding")
    return instance, solve_chance_constrained(instance.mdp, instance.costs, instance.delta)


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
