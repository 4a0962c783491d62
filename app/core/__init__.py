"""The pure numeric core: numpy, scipy and small compiled kernels.

No HTTP, no pydantic, no viser, no files.
"""
