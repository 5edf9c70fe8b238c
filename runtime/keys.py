"""Key expressions, namespaced by fleet id so that two fleets on one network never mix."""


def est_key(fleet: str, robot: int) -> str:
    return f"fleet/{fleet}/est/{robot}"


def alive_key(fleet: str, robot: int | str) -> str:
    return f"fleet/{fleet}/alive/{robot}"


def truth_key(fleet: str, robot: int) -> str:
    return f"fleet/{fleet}/truth/{robot}"


def ctl_key(fleet: str, what: str) -> str:
    return f"fleet/{fleet}/ctl/{what}"


def status_key(fleet: str, robot: int) -> str:
    return f"fleet/{fleet}/status/{robot}"


def launcher_key(fleet: str) -> str:
    """The launcher's liveliness token: robots stop when it is gone (docs/reliability.md)."""
    return f"fleet/{fleet}/ctl/launcher"


def recording_key(fleet: str, robot: int) -> str:
    """Where a robot on another host serves its recording at the end of a run (runtime/fetch.py)."""
    return f"fleet/{fleet}/rec/{robot}"
