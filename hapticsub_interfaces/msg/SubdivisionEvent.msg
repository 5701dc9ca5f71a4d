# A subdivision, re-subdivision or coarsening of the simulated mesh (recorded into bags).
builtin_interfaces/Time stamp   # stamp of the pose whose step caused it
string event                    # subdivide | resubdivide | coarsen
int32 contact_node              # the new contact node (-1 after coarsening)
int32 n_nodes                   # nodes of the mesh after the event
uint64 step                     # haptic step count at the event
