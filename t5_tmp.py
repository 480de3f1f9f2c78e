import numpy as np, time, sys
from lqgf_opt import load_problem, solve, LQGSystem, Forecast
from lqgf_opt.model.problem import Problem
from lqgf_opt.stacked import build_structure
from lqgf_opt.stacked.conic import *
from lqgf_opt.stacked.constrained_cvxpy import solve_conic_cvxpy
T=int(sys.argv[1])
p = load_problem('examples/robot.json'); s=p.system
s2=LQGSystem.create(s.A[0],s.B[0],s.C[0],s.Q[0],s.R[0],s.X,s.V[0],horizon=T,x0_mean=[3,0,3,0])
fc=Forecast.window(p.forecast.params["W"], horizon=T, H=5, gamma=0.5, alpha=1.0)
cons=[{"type":"box","signal":"u","lower":-8,"upper":8,"risk":0.05,"steps":"all"},{"type":"chance","signal":"x","coefficients":[1,0,0,0],"bound":9,"risk":0.05,"steps":{"from":1,"to":T}}]
p=Problem(s2, fc, constraints=cons)
t=time.time(); st=build_structure(p); prog=build_conic(st, p.constraints); print("build", time.time()-t)
for f in [solve_conic_cvxpy, lambda pr: solve_conic_clarabel(pr.P, pr.A, pr.b, pr.cones)]:
    t=time.time(); out=f(prog); print(out.label, out.status, out.solver_status, out.iterations, out.build_s, out.solve_s, time.time()-t)
    print(0.5*out.v@prog.P@out.v, conic_residuals(prog, out.v, out.y))
from lqgf_opt.stacked.constrained_casadi import solve_conic_casadi
t=time.time(); out, cmp = solve_conic_casadi(st, p.constraints, prog); print(out.label, out.status, out.iterations, out.build_s, out.solve_s, time.time()-t, cmp)
print(0.5*out.v@prog.P@out.v)
