import numpy as np, time, scipy.sparse as sp, clarabel, sys, json
from lqgf_opt import load_problem, solve, LQGSystem, Forecast
from lqgf_opt.model.problem import Problem
from lqgf_opt.stacked import build_structure
from lqgf_opt.stacked.constraints import *
from lqgf_opt.stacked.clarabel_qp import CLARABEL_TOLERANCES, clarabel_settings
T=int(sys.argv[1]); which=sys.argv[2]; extra=json.loads(sys.argv[3]) if len(sys.argv)>3 else {}
p = load_problem('examples/robot.json'); s=p.system
s2=LQGSystem.create(s.A[0],s.B[0],s.C[0],s.Q[0],s.R[0],s.X,s.V[0],horizon=T,x0_mean=[3,0,3,0])
fc=Forecast.window(p.forecast.params["W"], horizon=T, H=5, gamma=0.5, alpha=1.0)
cons=[]
if 'u' in which: cons.append({"type":"box","signal":"u","lower":-8,"upper":8,"risk":0.05,"steps":"all"})
if 'U' in which: cons.append({"type":"chance","signal":"u","coefficients":[1,0],"bound":8,"risk":0.05,"steps":"all"})
if 'x' in which: cons.append({"type":"chance","signal":"x","coefficients":[1,0,0,0],"bound":9,"risk":0.05,"steps":{"from":1,"to":T}})
if "B" in which: cons.append({"type":"chance","signal":"u","coefficients":[1,0],"bound":2,"risk":0.05,"steps":"all"})
if "e" in which: cons.append({"type":"expected","signal":"u","weight":[[1,0],[0,1]],"budget":1500,"steps":"all"})
p=Problem(s2, fc, constraints=cons)
ref = solve(p.unconstrained())
t0=time.time()
st = build_structure(p)
lay = mean_layout(st)
Aeq, beq = st.equality()
Am, bm = mean_equality(st)
rows = constraint_rows(st, p.constraints)
P = 2*sp.block_diag([st.objective(), mean_weight(st), sp.csc_matrix((rows.n_aux,rows.n_aux))], format="csc")
A = sp.vstack([sp.hstack([Aeq, sp.csc_matrix((Aeq.shape[0], lay.nv-lay.nz+rows.n_aux))]), sp.hstack([Am, sp.csc_matrix((Am.shape[0], rows.n_aux))]), rows.A], format='csc')
b = np.concatenate([beq, bm, rows.b])
cones=[clarabel.ZeroConeT(Aeq.shape[0]+Am.shape[0])]+[clarabel.SecondOrderConeT(d) if k=='soc' else clarabel.NonnegativeConeT(d) for k,d in rows.cones]
t1=time.time()
opts = dict(CLARABEL_TOLERANCES); opts["static_regularization_constant"]=1e-12
opts.update({"direct_solve_method":"qdldl","iterative_refinement_max_iter":10,"iterative_refinement_reltol":1e-13,"iterative_refinement_abstol":1e-12})
opts.update(extra)
S = clarabel.DefaultSolver(sp.triu(P).tocsc(), np.zeros(lay.nv+rows.n_aux), A, b, cones, clarabel_settings(**opts))
sol = S.solve(); t2=time.time()
print(which, sol.status, sol.iterations, "build %.2f solve %.2f per-it %.2f"%(t1-t0, t2-t1, (t2-t1)/max(1,sol.iterations)), "nv", lay.nv, "rows", A.shape[0], "nnzA", A.nnz)
print("J_c %.10g J* %.10g"%(sol.obj_val, ref.cost.total), sol.r_prim, sol.r_dual)
