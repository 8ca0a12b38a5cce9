NAME LPFREE
ROWS
 N cost
 L lim
 G floor
COLUMNS
 M1 'MARKER' 'INTORG'
 a cost -1 lim 1
 M2 'MARKER' 'INTEND'
 b cost -2 lim 1
 b floor 1
RHS
 RHS lim 4 floor 1
BOUNDS
 UP BND a 3
 UP BND b 2.5
 PL BND a
ENDATA
