NAME RZERO
ROWS
 N obj
 E e1
 L l1
 G g1
COLUMNS
 x obj -1 e1 1
 x l1 1 g1 1
 y obj -1 e1 -1
 y l1 1
RHS
 RHS e1 0.25 l1 1.5 g1 0.1
RANGES
 RNG e1 0 l1 0
BOUNDS
 FR BND x
 FR BND y
QUADOBJ
 x x 1
 y y 1
ENDATA
