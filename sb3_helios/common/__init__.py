"""Shared helpers: errors, atomic file writes, seeding, input validation, the headless GL backend."""


def _quiet_farama_notifications() -> None:
    """Drop gymnasium-robotics' import-time notice (the Adroit reward note, printed to stderr by every process).

    It concerns the Adroit envs only, never FrankaKitchen, yet printed on every command, ``--help``
    and ``--version`` included. Imported before gymnasium_robotics is (``sb3_helios`` imports this
    package first), it leaves every other notification in place.
    """
    try:
        from farama_notifications import notifications
    except Exception:  # noqa: BLE001 - optional dependency of gymnasium-robotics
        return
    if isinstance(notifications, dict):
        notifications.pop("gymnasium_robotics", None)


_quiet_farama_notifications()


def _select_headless_gl() -> None:
    """Where no display exists and MUJOCO_GL is unset, set it to an installed headless backend (before MuJoCo is imported)."""
    from sb3_helios.common.gl import select_gl_backend

    select_gl_backend()


_select_headless_gl()
