kind: csv   # <run dir>/logs/scalars/<metric>.csv, rows "frame,value"
