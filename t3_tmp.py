import time, numpy as np
from lqgf_opt import load_problem, LQGSystem, Forecast
from lqgf_opt.stacked import solve_stacked
import sys
T=int(sys.argv[1])
p=load_problem('examples/robot.json'); s=p.system
s2=LQGSystem.create(s.A[0],s.B[0],s.C[0],s.Q[0],s.R[0],s.X,s.V[0],horizon=T)
fc=Forecast.window(p.forecast.params["W"], horizon=T, H=5, gamma=0.5, alpha=1.0)
for b in ["cvxpy","casadi"]:
    t=time.time(); r=solve_stacked(s2,fc,backend=b); print(b, r.build_s, r.solve_s, r.iterations, time.time()-t)
