import numpy as np, time, scipy.sparse as sp, clarabel
from lqgf_opt import load_problem, solve
from lqgf_opt.stacked import build_structure
from lqgf_opt.stacked.constraints import *
from lqgf_opt.stacked.clarabel_qp import CLARABEL_TOLERANCES, clarabel_settings
p = load_problem('examples/robot.json')
p = p.with_system(p.system.with_means([3,0,3,0],[0,0,0,0]))
ub = float(__import__('sys').argv[1])
p = p.with_constraints([{"type":"box","signal":"u","lower":-ub,"upper":ub,"risk":0.05,"steps":"all"},
                        {"type":"chance","signal":"x","coefficients":[1,0,0,0],"bound":6,"risk":0.05,"steps":{"from":1,"to":50}}])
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
S = clarabel.DefaultSolver(sp.triu(P).tocsc(), np.zeros(lay.nv), A, b, cones, clarabel_settings(**opts))
sol = S.solve(); t2=time.time()
print(sol.status, sol.iterations, "build", t1-t0, "solve", t2-t1, "nv", lay.nv, "rows", A.shape[0])
v = np.array(sol.x)
print("J_c", sol.obj_val, "J*", ref.cost.total, "mean", ref.cost.mean)
z, xb, ub_ = lay.split(v)
print(np.round(ub_[:3],4), np.round(ref.u_mean[:3],4))
bv = block_values(rows, v, np.array(sol.z)[-rows.A.shape[0]:])
print(min(x['margin'] for x in bv), sum(x['margin']<1e-6 for x in bv))
