"""Device selection shared by every public object ("cpu", "cuda", "cuda:N")."""

import warp as wp

__all__ = ["resolve_device"]


def resolve_device(device=None) -> wp.Device:
    """Return the Warp device for ``device``.

    Args:
        device: ``None`` (the first CUDA device if present, else the CPU), ``"cpu"``, ``"cuda"``,
            ``"cuda:N"`` or a ``warp.context.Device``.

    Raises:
        ValueError: if the device does not exist on this machine.
    """
    wp.init()
    if device is None:
        return wp.get_device(wp.get_preferred_device())
    if isinstance(device, wp.Device):
        return device
    if not isinstance(device, str):
        raise ValueError(f"device must be None, 'cpu', 'cuda' or 'cuda:N'; got {device!r}")
    try:
        return wp.get_device(device)
    except Exception:
        available = ", ".join(d.alias for d in wp.get_devices())
        raise ValueError(f"device {device!r} is not available; available devices: {available}") from None
