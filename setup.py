"""The optional C extension: a region of a JPEG decoded with libjpeg-turbo (``jointvision.io._cropjpeg``).

Built where a C compiler and libjpeg-turbo's headers are there (Debian: gcc, libjpeg62-turbo-dev); where they
are not, the install goes on without it and JPEG frames are decoded by their top rows instead
(``jointvision.io.jpeg.decode_gray_region``)."""

from setuptools import Extension, setup

setup(ext_modules=[Extension("jointvision.io._cropjpeg", ["src/jointvision/io/_cropjpeg.c"], libraries=["jpeg"],
                             optional=True)])
