"""REST API: routes (``rest``), bodies and answers (``models``), access control (``auth``)."""

from .rest import LEASE_HEADER, create_app

__all__ = ["LEASE_HEADER", "create_app"]
