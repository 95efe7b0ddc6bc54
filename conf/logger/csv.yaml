kind: csv   # <run dir>/logs/scalars/<group>/<metric>.csv, rows "frame,value"
