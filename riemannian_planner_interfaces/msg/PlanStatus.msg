# Published on ~/status for every plan the node makes.
builtin_interfaces/Time stamp
# Number of the plan in this node run: 1, 2, ... (none skipped, none repeated); 0: not a plan,
# a topic goal the node refused unplanned (error_code NOT_ACTIVE: it was not active).
uint64 plan_id
# 'service', 'action' or 'topic'.
string source
bool success
int32 error_code
string message
float64 cost
float64 duration
float64 solve_time
int32 iterations
string strategy
