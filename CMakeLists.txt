cmake_minimum_required(VERSION 3.24)
project(wam_testbed LANGUAGES CXX)
add_subdirectory(control)
