"""Import formats: corridor JSON/CSV, observed fields (CSV long, .npy/Parquet matrices), trajectories.

Every loader raises :class:`DataFormatError` (a ``ValueError``) naming the file, the row or column
and the fix; loaders are pure (they return objects and store nothing), so a file that fails leaves
nothing behind.
"""

from ccong.io.errors import DataFormatError

__all__ = ["DataFormatError"]
