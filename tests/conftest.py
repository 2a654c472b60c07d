import os

import pytest


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="run the slow suites (long simulations); CI sets this")


def pytest_configure(config):
    if os.environ.get("FOOTFALL_RUN_SLOW") == "1":
        config.option.run_slow = True


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="slow suite: pass --run-slow (CI does)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def hyq():
    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel
    return RobotModel(load_robot("hyq"))


@pytest.fixture(scope="session")
def pegasus():
    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel
    return RobotModel(load_robot("pegasus"))
