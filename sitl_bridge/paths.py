"""Where the data folders (JSBSim aircraft, scenarios, policies) live.

In a source checkout they are the repository's top-level ``aircraft/``, ``scenarios/`` and
``policies/`` folders, next to the ``sitl_bridge`` package. In an installed package they are
package data under ``sitl_bridge/_data/``. Standard library only.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent
_CHECKOUT_DIR = _PACKAGE_DIR.parent
_DATA_DIR = _PACKAGE_DIR / "_data"


def _data_dir(name: str) -> Path:
    """Return the checkout's top-level folder ``name`` if it exists, else the package data one.

    Parameters
    ----------
    name : str
        Folder name, e.g. ``"aircraft"``.

    Returns
    -------
    pathlib.Path
        Absolute path (it may not exist when neither location holds the folder).
    """
    checkout = _CHECKOUT_DIR / name
    if checkout.is_dir():
        return checkout
    return _DATA_DIR / name


def aircraft_dir() -> Path:
    """Folder holding the JSBSim aircraft models (``aircraft/NAME/NAME.xml``).

    Returns
    -------
    pathlib.Path
        Top-level ``aircraft/`` of a source checkout, else ``sitl_bridge/_data/aircraft``.
    """
    return _data_dir("aircraft")


def scenarios_dir() -> Path:
    """Folder holding the scenario files.

    Returns
    -------
    pathlib.Path
        Top-level ``scenarios/`` of a source checkout, else ``sitl_bridge/_data/scenarios``.
    """
    return _data_dir("scenarios")


def policies_dir() -> Path:
    """Folder holding trained policies.

    Returns
    -------
    pathlib.Path
        Top-level ``policies/`` of a source checkout, else ``sitl_bridge/_data/policies``.
    """
    return _data_dir("policies")
