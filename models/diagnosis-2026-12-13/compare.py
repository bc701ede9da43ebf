import sys,csv,statistics as st
runs={f:{int(r['step']):r for r in csv.DictReader(open(f))} for f in sys.argv[1:]}
common=sorted(set.intersection(*[set(v) for v in runs.values()]))
print("common steps",len(common))
B=20
for i in range(0,len(common),B):
    c=common[i:i+B]
    print("%3d-%3d "%(c[0],c[-1])+"  ".join("%s r%.2f"%(f.split('.')[0], st.median([float(runs[f][s]['data_loss'])/float(runs[f][s]['oracle_loss']) for s in c])) for f in runs))
