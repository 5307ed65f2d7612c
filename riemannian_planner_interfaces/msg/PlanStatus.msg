# Published on ~/status for every plan the node makes.
builtin_interfaces/Time stamp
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
