# Whether a consumer node is ready for a run (latched, one per node): its files loaded and its
# inputs subscribed. Sources start a run only once the consumers they wait for are ready.

string node                   # the node's name
bool ready                    # true once it can process a run's first sample
string message                # what it is doing (its /diagnostics message), e.g. why it is not ready
