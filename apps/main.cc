#include "apps/cli.h"

int main(int argc, char** argv) { return mocap::apps::runCli(argc, argv); }
