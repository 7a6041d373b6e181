"""Reading and writing files: measurement / result CSV (``measurement``)."""
