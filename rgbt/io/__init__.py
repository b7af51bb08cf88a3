"""Image reading: one place that turns a file into an array and names the file when it cannot.

Thermal cameras hand their data over in several shapes, and the calibration and the dataset each
need the most faithful scalar the file holds:

- 8-bit grey (already tone-mapped by the camera), 16-bit grey PGM/PNG/TIFF (raw counts), float TIFF;
- radiometric JPEGs: DJI R-JPEG (raw uint16 in the APP3 segments, e.g. Mavic 2 Enterprise Advanced)
  and FLIR R-JPEG (an ``FFF`` record stream in the APP1 ``FLIR`` segments holding a PNG or raw image);
- false-colour ("palette") images, where the scalar is recovered by projecting every pixel onto the
  palette's colour curve: a known palette (iron, rainbow, white-hot, black-hot, jet, ...) when the
  colours fit it, otherwise a curve inferred from the image's own colours. Luminance would not do:
  iron and rainbow palettes are not monotonic in brightness.

``read_thermal(path, mode)`` picks among these and says in its ``info`` dict what it did.

Every reader checks the size a file claims, from its header, before decoding a pixel (the pixel budget,
:mod:`~rgbt.io.budget`): over 250 megapixels (``max_pixels=``, ``set_max_image_pixels``,
``RGBT_MAX_IMAGE_PIXELS``) or less data than that size needs is an ``ImageBudgetError`` naming the file.
A decoder outside this package calls ``check_pixel_budget(path)`` first (or opens through ``open_pillow``).

Modules: :mod:`~rgbt.io.images` (``read_image``), :mod:`~rgbt.io.jpeg` (marker segments),
:mod:`~rgbt.io.headers` (sizes from headers), :mod:`~rgbt.io.budget` (the pixel budget),
:mod:`~rgbt.io.radiometric` (DJI / FLIR raw), :mod:`~rgbt.io.palettes`, :mod:`~rgbt.io.thermal`
(``read_thermal``), :mod:`~rgbt.io.xmp` (DJI drone metadata from XMP), :mod:`~rgbt.io.depth` (depth images).
This package only re-exports them.
"""

from rgbt.errors import ImageBudgetError
from rgbt.io.budget import (
    DEFAULT_MAX_PIXELS,
    MAX_PIXELS_ENV,
    check_pixel_budget,
    image_size,
    max_image_pixels,
    open_pillow,
    set_max_image_pixels,
)
from rgbt.io.depth import depth_to_metres, read_depth
from rgbt.io.images import IMAGE_SUFFIXES, ImageReadError, decode_image, read_image
from rgbt.io.palettes import PALETTES, infer_palette, palette_lut, palette_to_scalar
from rgbt.io.radiometric import read_radiometric_jpeg
from rgbt.io.thermal import THERMAL_MODES, read_thermal
from rgbt.io.xmp import DroneMetadata, XmpError, read_drone_metadata

__all__ = [
    "DEFAULT_MAX_PIXELS",
    "IMAGE_SUFFIXES",
    "MAX_PIXELS_ENV",
    "ImageBudgetError",
    "ImageReadError",
    "check_pixel_budget",
    "decode_image",
    "image_size",
    "max_image_pixels",
    "open_pillow",
    "set_max_image_pixels",
    "read_image",
    "read_thermal",
    "read_radiometric_jpeg",
    "palette_to_scalar",
    "infer_palette",
    "palette_lut",
    "PALETTES",
    "THERMAL_MODES",
    "DroneMetadata",
    "XmpError",
    "read_drone_metadata",
    "depth_to_metres",
    "read_depth",
]
