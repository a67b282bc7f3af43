// The MPI process's life: start (the thread level the task graph needs), and the ends, a clean one and one with an
// error, which leave every rank with the same exit status.
#pragma once
#include <mpi.h>

#include <string>

namespace granular::comm {

struct Process {
  int rank = 0, size = 1;
  bool serialized = false;  // MPI_THREAD_SERIALIZED (or more) provided: halo tasks may call MPI from any thread
};

// MPI_Init_thread asking for MPI_THREAD_SERIALIZED, with MPI_ERRORS_RETURN on the world communicator (errors come
// back as return codes, turned into exceptions by check_mpi).
Process start(int* argc, char*** argv);

// MPI_Finalize; returns code.
int finish(int code);

// Ends every rank with the same status after an error. If all ranks reach here (the error was raised
// collectively) they leave through MPI_Finalize and only rank 0 prints; if some rank never arrives (an error only
// some ranks saw), each rank that did prints its message and MPI_Abort takes all down, so the message is seen once
// in the common case and never lost.
int finish_error(int code, const std::string& msg);

// The number of ranks of comm on this rank's node (those that share its memory). Collective.
int ranks_on_node(MPI_Comm comm);

// A duplicate of a communicator, freed with the object: a message space of its own for one part of the program
// (the analysis), so that its collectives never match another part's. Collective to make; not copyable.
class OwnComm {
 public:
  explicit OwnComm(MPI_Comm parent);
  ~OwnComm();
  OwnComm(const OwnComm&) = delete;
  OwnComm& operator=(const OwnComm&) = delete;
  MPI_Comm get() const { return comm_; }

 private:
  MPI_Comm comm_ = MPI_COMM_NULL;
};

}  // namespace granular::comm
