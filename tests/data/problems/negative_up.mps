NAME NEGUP
ROWS
 N obj
 L r1
COLUMNS
 x obj 1 r1 1
 y obj 1 r1 1
 z obj -1
RHS
 RHS r1 -1
BOUNDS
 LO BND x -4
 UP BND x -2
 UP BND y -0.5
 MI BND z
 UP BND z 0
QUADOBJ
 x x 1
 y y 1
 z z 1
ENDATA
