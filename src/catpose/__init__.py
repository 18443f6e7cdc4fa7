"""catpose: label-free category-level object pose and size estimation from depth.

Importing catpose loads neither Mitsuba nor Dr.Jit; :mod:`catpose.backend` does so on
first use. Sub-packages: :mod:`catpose.geometry`, :mod:`catpose.render`,
:mod:`catpose.io`, :mod:`catpose.errors`.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
