"""State Studio: environmental state recognition with pre-trained vision-language models and a GA over prompts."""

import os as _os

__version__ = "0.1.0"

#: The most pixels a decoded image may have (studio.imageio.MAX_PIXELS). It lives here because OpenCV reads
#: OPENCV_IO_MAX_IMAGE_PIXELS once, when cv2 is first imported, and every entry point (CLI, app, runtime, tests)
#: imports this package before cv2: OpenCV then refuses an oversized PNG, JPEG, BMP, TIFF or WebP before it
#: allocates the pixels, even one whose header our own check cannot read. A smaller value set by the user is kept.
MAX_IMAGE_PIXELS = 40_000_000


def _cap_opencv_pixels() -> None:
    try:
        current = int(_os.environ.get("OPENCV_IO_MAX_IMAGE_PIXELS", ""))
    except ValueError:
        current = 0
    if not 0 < current <= MAX_IMAGE_PIXELS:
        _os.environ["OPENCV_IO_MAX_IMAGE_PIXELS"] = str(MAX_IMAGE_PIXELS)


_cap_opencv_pixels()
