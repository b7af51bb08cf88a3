"""Layer-0 helpers shared by every stage: files on disk, small array operations, optional dependencies."""

from .arrays import bilinear, percentiles, to_gray, to_uint8
from .checks import as_int, describe, is_real, real_array
from .files import (
    IMAGE_SUFFIXES,
    atomic_write_bytes,
    atomic_write_text,
    fsync_dir,
    jsonable,
    list_images,
    read_json_file,
    read_text_file,
)
from .loader import pass_through
from .optional import optional_import
from .residuals import rms

__all__ = [
    "IMAGE_SUFFIXES",
    "as_int",
    "atomic_write_bytes",
    "atomic_write_text",
    "bilinear",
    "describe",
    "fsync_dir",
    "is_real",
    "jsonable",
    "list_images",
    "optional_import",
    "pass_through",
    "percentiles",
    "read_json_file",
    "read_text_file",
    "rms",
    "real_array",
    "to_gray",
    "to_uint8",
]
