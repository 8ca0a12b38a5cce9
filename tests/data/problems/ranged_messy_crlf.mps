* a stranger's QP: every row type, RANGES on L/G/E rows, negative UP, MI, FR, a constant
NAME 	  	  	  	  	 RANGED
ROWS
 N 	 obj
 L 	 c1
 G 	 c2
 E 	 c3
COLUMNS
 	  * an indented comment

 	  	 x1 	  	  	  	 obj 	  	  	  1.0 	  	  	  	  	 c1 	  	  	  	 1.0
	x1	c2	1.0	$ MPS inline comment
 	  	 x2 	  	  	  	 obj 	  	  	  -2.0 	  	  	  	  c1 	  	  	  	 1.0
 	  	 x2 	  	  	  	 c3 	  	  	  	 1.0
 	  	 x3 	  	  	  	 c2 	  	  	  	 1.0 	  	  	  	  	 c3 	  	  	  	 -1.0
RHS
 	  	 rhs 	  	  	  obj 	  	  	  -3.5
 	  	 rhs 	  	  	  c1 	  	  	  	 4.0 	  	  	  	  	 c2 	  	  	  	 -1.0
 	  	 rhs 	  	  	  c3 	  	  	  	 0.5
RANGES
 	  	 rng 	  	  	  c3 	  	  	  	 -2.0 	  	  	  	  c1 	  	  	  	 6.0
BOUNDS
 UP bnd 	  	  	  x1 	  	  	  	 -1.0
 MI bnd 	  	  	  x2
 UP bnd 	  	  	  x2 	  	  	  	 3.0
 FR bnd 	  	  	  x3
QUADOBJ
 	  	 x1 	  	  	  	 x1 	  	  	  	 2.0
 	  	 x2 	  	  	  	 x1 	  	  	  	 0.5
 	  	 x2 	  	  	  	 x2 	  	  	  	 1.0
 	  	 x3 	  	  	  	 x3 	  	  	  	 4.0
ENDATA
