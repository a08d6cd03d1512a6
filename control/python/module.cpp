#include <nanobind/nanobind.h>
namespace nb = nanobind;
NB_MODULE(_wamctl, m) { m.doc() = "WAM controller core"; }
