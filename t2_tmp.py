import numpy as np, time, scipy.sparse as sp, clarabel, sys, json
from lqgf_opt import load_problem, solve
from lqgf_opt.stacked import build_structure
from lqgf_opt.stacked.constraints import *
from lqgf_opt.stacked.clarabel_qp import CLARABEL_TOLERANCES, clarabel_settings
from lqgf_opt.paper.context import *
T=int(sys.argv[1]); extra=json.loads(sys.argv[2]) if len(sys.argv)>2 else {}
p = load_problem('examples/robot.json')
from lqgf_opt import LQGSystem, Forecast
s=p.system
s2=LQGSystem.create(s.A[0],s.B[0],s.C[0],s.Q[0],s.R[0],s.X,s.V[0],horizon=T,x0_mean=[3,0,3,0])
fc=Forecast.window(p.forecast.params["W"], horizon=T, H=5, gamma=0.5, alpha=1.0) if "W" in p.forecast.params else None
from lqgf_opt.model.problem import Problem
p=Problem(s2, fc, constraints=[{"type":"box","signal":"u","lower":-8,"upper":8,"risk":0.05,"steps":"all"},
                        {"type":"chance","signal":"x","coefficients":[1,0,0,0],"bound":9,"risk":0.05,"steps":{"from":1,"to":T}}])
ref = solve(p.unconstrained())
t0=time.time()
st = build_structure(p)
lay = mean_layout(st)
Aeq, beq = st.equality()
Am, bm = mean_equality(st)
rows = constraint_rows(st, p.constraints)
P = 2*sp.block_diag([st.objective(), mean_weight(st)], format='csc')
A = sp.vstack([sp.hstack([Aeq, sp.csc_matrix((Aeq.shape[0], lay.nv-lay.nz))]), Am, rows.A], format='csc')
b = np.concatenate([beq, bm, rows.b])
cones=[clarabel.ZeroConeT(Aeq.shape[0]+Am.shape[0])]+[clarabel.SecondOrderConeT(d) if k=='soc' else clarabel.NonnegativeConeT(d) for k,d in rows.cones]
t1=time.time()
opts = dict(CLARABEL_TOLERANCES); opts["static_regularization_constant"]=1e-12
opts.update(extra)
S = clarabel.DefaultSolver(sp.triu(P).tocsc(), np.zeros(lay.nv), A, b, cones, clarabel_settings(**opts))
sol = S.solve(); t2=time.time()
print(sol.status, sol.iterations, "build %.2f solve %.2f"%(t1-t0, t2-t1), "nv", lay.nv, "rows", A.shape[0], "nnzA", A.nnz)
print("J_c %.10g J* %.10g"%(sol.obj_val, ref.cost.total), sol.r_prim, sol.r_dual)
