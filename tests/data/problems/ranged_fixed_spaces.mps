NAME          RANGED FIXED
ROWS
 N  obj
 L  row 1
 G  row 2
 E  row 3
COLUMNS
    x 1       obj       1.0            row 1     1.0
    x 1       row 2     1.0
    x 2       obj       -2.0           row 1     1.0
    x 2       row 3     1.0
    x 3       row 2     1.0            row 3     -1.0
RHS
    rhs       obj       -3.5
    rhs       row 1     4.0            row 2     -1.0
              row 3     0.5
RANGES
    rng       row 3     -2.0           row 1     6.0
BOUNDS
 UP bnd       x 1       -1.0
 MI bnd       x 2
 UP bnd       x 2       3.0
 FR bnd       x 3
QUADOBJ
    x 1       x 1       2.0
    x 2       x 1       0.5
    x 2       x 2       1.0
    x 3       x 3       4.0
ENDATA
