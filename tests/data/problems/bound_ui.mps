NAME LPFREE
ROWS
 N cost
 L lim
 G floor
COLUMNS
 a cost -1 lim 1
 b cost -2 lim 1
 b floor 1
RHS
 RHS lim 4 floor 1
BOUNDS
 UP BND a 3
 UI BND b 4
 PL BND a
ENDATA
