"""Readers for microscope vendor files (OME-Zarr, Zeiss CZI, Nikon ND2, Leica LIF, Imaris IMS).

Each module opens one format lazily and returns a :class:`~airwayimg.formats._base.VendorImage`;
its reading library is imported only when a file of that format is opened, so the package
works without them. Use them through :func:`airwayimg.io.read_stack` (or
:func:`airwayimg.io.open_stack`), which picks the reader from the file's suffix
(:data:`airwayimg.io.STACK_READERS`).
"""
